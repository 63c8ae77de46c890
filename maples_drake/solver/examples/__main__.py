"""``python -m maples_drake.solver.examples``: rewrites the example PROBLEM.json files."""

from maples_drake.solver.examples import write_examples

for written in write_examples():
    print(written)

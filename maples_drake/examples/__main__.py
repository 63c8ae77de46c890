"""``python -m maples_drake.examples``: rewrites the example PROBLEM.json files."""

from maples_drake.examples import write_examples

for written in write_examples():
    print(written)

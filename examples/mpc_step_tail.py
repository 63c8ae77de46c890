"""Where the AL-iLQR MPC's step-time tail comes from, at 500 Hz next to an obstacle.

Runs the scene of ``maples-drake bench --only step_times`` (``diagrams/pick_500hz.yaml`` with the
table and the 5 cm sphere of ``diagrams/obstacle.yaml``, the operator reaching through the sphere
and back) with the MPC for ``--seconds`` of simulated time, times every solve the MPC block makes
(thread CPU time, so that waiting for the CPU does not count), and prints how the slowest solves
differ from the rest: their status, iterations, the CPU time per inner step, and how many speed-box
rows are active at the answer::

    .venv/bin/python -m examples.mpc_step_tail --seconds 12

A diagnostic, outside the package: it wraps :meth:`maples_drake.solver.al_ilqr.PreparedSolver.solve`
for the run (the MPC block's prepared solver calls it), and changes nothing else.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import time
from collections.abc import Iterator

import numpy as np

from maples_drake.apps import bench
from maples_drake.assembly.diagram import build_diagram, simulate
from maples_drake.solver import al_ilqr


@contextlib.contextmanager
def recorded_solves() -> Iterator[list[dict]]:
    """Every :meth:`~maples_drake.solver.al_ilqr.PreparedSolver.solve` call inside the block, one
    dict each."""
    records: list[dict] = []
    honest = al_ilqr.PreparedSolver.solve

    def solve(self, *args, **kwargs):
        warm = not np.isnan(self.penalty[0])
        start = time.thread_time()
        solution = honest(self, *args, **kwargs)
        u_max = self.constraints.u_max
        records.append(
            dict(
                cpu_ms=1e3 * (time.thread_time() - start),
                warm=warm,
                status=str(solution.status[0]),
                outer=int(solution.outer_iterations[0]),
                inner=int(solution.inner_iterations[0]),
                box_rows=int(np.sum(np.abs(solution.u[0]) >= u_max - 1e-9)) if u_max else 0,
            )
        )
        return solution

    al_ilqr.PreparedSolver.solve = solve
    try:
        yield records
    finally:
        al_ilqr.PreparedSolver.solve = honest


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=12.0, help="simulated time, s")
    args = parser.parse_args(argv)
    scenario = bench.step_time_scenario()
    operator = bench.obstacle_round_trips(scenario, args.seconds)
    simulate(build_diagram(scenario, controller="mpc"), duration=0.5)  # warm-up
    maples = build_diagram(scenario, controller="mpc", operator=operator)
    with recorded_solves() as records:
        simulate(maples, duration=args.seconds)
    cpu = np.array([r["cpu_ms"] for r in records])
    slow = cpu >= np.percentile(cpu, 99.0)
    print(f"{len(records)} solves in {args.seconds:g} s of the 500 Hz obstacle scene")
    kinds = collections.Counter(
        ("warm" if r["warm"] else "cold (retry)", r["status"]) for r in records
    )
    for (start, status), count in sorted(kinds.items()):
        print(f"  {start:>12} {status:<20} {count}")
    p = np.percentile(cpu, [50, 99, 99.9, 100])
    print("solve CPU time p50 / p99 / p99.9 / max [ms]: " + " / ".join(f"{v:.3f}" for v in p))
    print("                          all solves   slowest 1 %")
    for key, label in (("inner", "inner steps"), ("outer", "outer iterations")):
        values = np.array([r[key] for r in records])
        print(
            f"  {label + ', median':<24} {np.median(values):10.1f} {np.median(values[slow]):13.1f}"
        )
    inner = np.maximum([r["inner"] for r in records], 1)
    per = cpu / inner
    print(
        f"  {'ms per inner step, median':<24} {np.median(per):10.3f} {np.median(per[slow]):13.3f}"
    )
    rows = np.array([r["box_rows"] for r in records])
    print(
        f"  {'active box rows, median':<24} {np.median(rows):10.0f} {np.median(rows[slow]):13.0f}"
    )
    unconverged = np.array([r["status"] != "converged" for r in records])
    print(
        f"  {'not converged [%]':<24} {100 * unconverged.mean():10.2f} {100 * unconverged[slow].mean():13.2f}"
    )


if __name__ == "__main__":
    main()

"""The README's reproduction table: RoboTasks9 openbox / pouring / bottle2shelf, every demo.

For N = 10, 50, 100 and both fitting objectives (the paper's forcing regression, the default,
and ``objective="trajectory"``), rolled out at the demonstration's dt with its own start, goal
and tau, started with the recording's initial twist and at rest. RMSE against the raw samples
(position in mm, geodesic orientation in mrad), median / worst over the 9 demos.

Run (from the repository root)::

    python benchmarks/reproduce_table.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_core import ori_rmse, pos_rmse, robotasks_demo  # noqa: E402

import cdmp  # noqa: E402

TASKS = ("openbox", "pouring", "bottle2shelf")
CASES = [(10, "forcing"), (10, "trajectory"), (50, "forcing"), (50, "trajectory"), (100, "forcing")]


def main() -> None:
    print("| task | N | objective | start | position RMSE (mm) median / worst "
          "| orientation RMSE (mrad) median / worst | demos over 0.5 mm / 6 mrad |")
    print("|---|---|---|---|---|---|---|")
    for task in TASKS:
        demos = [robotasks_demo(task, i) for i in range(9)]
        for N, obj in CASES:
            rows = {"demo twist": [], "rest": []}
            for d in demos:
                m = cdmp.fit(d, n_basis=N, objective=obj)
                dt = float(d.t[1] - d.t[0])
                for start, kw in (("demo twist", dict(start_velocity=d.velocity[0],
                                                      start_angular_velocity=d.angular_velocity[0])),
                                  ("rest", {})):
                    tr = m.rollout(dt=dt, duration=d.duration, **kw)
                    rows[start].append((pos_rmse(tr.position, d.position),
                                        ori_rmse(tr.orientation, d.orientation)))
            for start, r in rows.items():
                if N == 100 and start == "rest":
                    continue
                a = np.array(r)
                over = f"{int(np.sum(a[:, 0] > 0.5e-3))} / {int(np.sum(a[:, 1] > 6e-3))}"
                print(f"| {task} | {N} | {obj} | {start} | {1e3 * np.median(a[:, 0]):.3f} / "
                      f"{1e3 * a[:, 0].max():.3f} | {1e3 * np.median(a[:, 1]):.2f} / "
                      f"{1e3 * a[:, 1].max():.2f} | {over} |")


if __name__ == "__main__":
    main()

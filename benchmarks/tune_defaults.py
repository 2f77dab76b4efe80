"""How cdmp's default preset was chosen: a grid of fit settings on the *tuning* demonstrations only.

The tuning part is LASA (first demo of each of the 30 shapes) and three RoboTasks9 tasks
(platestandingtolying, matfolding, scoop, 3 demos each); openbox, pouring, bottle2shelf,
obstaclerotate, pan2stove, wineglass and the hand are held out (benchmarks/new_goals.py). Each
configuration is scored on the new-goal runs of :mod:`new_goals` at N = 10 and N = 50 against
movement_primitives on the same runs, by a criterion fixed before the run:

    score = share of runs no worse than movement_primitives in the position error at the end
            of the phase, the position error at t = tau_d, the shape error and the reproduction
            RMSE (from rest); ties broken by the median shape error;
            configurations whose worst peak-speed ratio exceeds 2 are out.

(The error at tau_d, issue #16's own target, and the tau law's reference joined the criterion
and the grid on 2026-12-20; before, the grid had no tau reference and the paper's was used.)

Run (minutes on 2 cores)::

    python benchmarks/tune_defaults.py [--demos-per-task 3] [--quick]
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_core  # noqa: E402,F401  (sets 1 BLAS thread first)
import new_goals as NG  # noqa: E402
import numpy as np  # noqa: E402

SCALINGS = ("diagonal", "rotation")
FITS = {"forcing": dict(objective="forcing", boundary=False, gating="phase"),
        "forcing+bc": dict(objective="forcing", boundary=True, gating="finite"),
        "trajectory": dict(objective="trajectory", boundary=False, gating="phase"),
        "trajectory+bc": dict(objective="trajectory", boundary=True, gating="finite")}
WIDTHS = (0.35, 0.5, 1.0)
REFERENCES = ("demonstration", "initial")
#: record keys compared with movement_primitives' (benchmarks/new_goals.py)
CRITERIA = ("p_phase", "p_tau_d", "shape", "repro")


def configs(quick: bool):
    grid = itertools.product(SCALINGS, FITS, WIDTHS if not quick else (1.0,), REFERENCES)
    return {f"{s}, {f}, width {w:g}, tau ref {t}": dict(spatial_scaling=s, width_factor=w, tau_reference=t, **FITS[f])
            for s, f, w, t in grid}


def score(rows, label):
    mine = [r for _, r in NG._indexed(rows) if r["method"].endswith(label)]
    ref = {(r["demo"], r["N"], i): r for i, r in NG._indexed(rows) if r["library"] == "movement_primitives"}
    ok, shapes, peaks, parts = [], [], [], []
    seen = {}
    for r in mine:
        key = (r["demo"], r["N"])
        i = seen.get(key, 0)
        seen[key] = i + 1
        b = ref.get((r["demo"], r["N"], i))
        if b is None:
            continue
        part = [r[k] <= b[k] * (1 + 1e-9) + 1e-12 for k in CRITERIA]
        parts.append(part)
        ok.append(all(part))
        shapes.append(r["shape"])
        peaks.append(r["peak"])
    return float(np.mean(ok)), float(np.median(shapes)), float(np.max(peaks)), len(ok), np.mean(parts, axis=0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos-per-task", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="one width, one demo per task, 5 LASA shapes")
    args = ap.parse_args(argv)
    demos = NG.split("tuning", demos_per_task=1 if args.quick else args.demos_per_task)
    if args.quick:
        demos = [d for d in demos if d[0] != "LASA"][:3] + [d for d in demos if d[0] == "LASA"][:5]
    cfg = configs(args.quick)
    t0 = time.perf_counter()
    rows = NG.new_goal_runs(demos, Ns=(10, 50), cdmp_configs=lambda N: {f"N={N} | {k}": v for k, v in cfg.items()})
    print(f"{len(demos)} tuning demonstrations, {len(rows)} runs in {time.perf_counter() - t0:.0f} s\n")
    res = []
    for k in cfg:
        res.append((k, *score(rows, f"| {k}")))
    res.sort(key=lambda r: (-(r[3] <= 2.0), -r[1], r[2]))
    print("| configuration | no worse than mp (phase-end error, error at tau_d, shape, reproduction) | each alone | "
          "median shape mm | worst peak ratio |")
    print("|---|---|---|---|---|")
    for k, s, sh, pk, n, parts in res:
        each = " / ".join(f"{100 * p:.0f} %" for p in parts)
        print(f"| {k} | {100 * s:.0f} % of {n} | {each} | {sh * 1e3:.3g} | {pk:.3g} |")
    print(f"\nchosen: {res[0][0]}")


if __name__ == "__main__":
    main()

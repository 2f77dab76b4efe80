"""Skills from several demonstrations: leave-one-out on RoboTasks9, cdmp against ProMP.

For every task and every held-out demonstration ``i`` of 9, each method learns from the other 8
and predicts demonstration ``i`` from its start and goal pose (cm -> m, 1000 samples over 10 s):

- ``cdmp dtw`` / ``cdmp none``: ``cdmp.fit(others, align=...)`` (N = 10), rolled out with the
  held-out start and goal at its duration;
- ``ProMP``: ``movement_primitives.promp.ProMP`` (0.9.1, 10 weights per dimension) learned with
  ``imitate`` (EM) on the 7-D pose (position and hemisphere-consistent quaternion components, the
  usual Euclidean treatment of a ProMP), conditioned with ``condition_position`` on the held-out
  start pose at ``t = 0`` and goal pose at ``t = 1`` (observation covariance 1e-10), mean trajectory,
  quaternions normalised;
- ``single (median)``: ``cdmp.fit`` of one other demonstration, the median over the 8.

Columns: position RMSE (mm) and geodesic orientation RMSE (rad) on the held-out time base, the
position RMSE after DTW-aligning the prediction to the held-out demonstration ("shape", mm: pace
differences removed), and the fit time (median over the folds; cdmp's includes the alignment).

Run (from the repository root)::

    python benchmarks/bench_multi.py            # all 9 tasks (about 2-3 minutes)
    python benchmarks/bench_multi.py --quick    # openbox, 3 folds
    python benchmarks/bench_multi.py --tasks openbox,pouring   # some tasks, all folds
"""

from __future__ import annotations

import os
import sys
import time
import warnings

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):   # one BLAS thread for
    os.environ.setdefault(_v, "1")                                         # both, before NumPy loads

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import cdmp  # noqa: E402
from cdmp import quaternion as Q  # noqa: E402
from cdmp.fitting.align import dtw_path  # noqa: E402
from cdmp.fitting.targets import rmse  # noqa: E402
from cdmp.io import data_dir  # noqa: E402

TASKS = ["openbox", "bottle2shelf", "platestandingtolying", "pouring", "matfolding", "obstaclerotate",
         "pan2stove", "scoop", "wineglass"]
N = 10
DT = 0.005


def load(task):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cdmp.CdmpWarning)
        return [cdmp.Demonstration.from_robotasks(data_dir() / "robotasks9" / f"{task}.npy", index=i)
                for i in range(9)]


def errors(p, q, demo):
    """(position RMSE m, orientation RMSE rad, shape RMSE m) of a prediction on demo's samples."""
    rp = rmse(np.linalg.norm(p - demo.position, axis=1))
    ro = rmse(Q.angle_between(q, demo.orientation))
    k = np.linspace(0, demo.n_samples - 1, 200).astype(int)
    path = dtw_path(p[k], demo.position[k], band=0.25)
    rs = rmse(np.linalg.norm(p[k][path[:, 0]] - demo.position[k][path[:, 1]], axis=1))
    return rp, ro, rs


def cdmp_predict(model, demo):
    tr = model.rollout(demo.position[0], demo.orientation[0], demo.position[-1], demo.orientation[-1],
                       time_scale=demo.duration / model.tau_d, duration=demo.duration, dt=DT)
    t = demo.t - demo.t[0]
    p = np.column_stack([np.interp(t, tr.t, tr.position[:, k]) for k in range(3)])
    q = Q.normalize(np.column_stack([np.interp(t, tr.t, tr.orientation[:, k]) for k in range(4)]))
    return p, q


def promp_fit(demos):
    from movement_primitives.promp import ProMP
    ref = demos[0].orientation[0]
    Y = []
    for d in demos:
        q = d.orientation if float(d.orientation[0] @ ref) >= 0 else -d.orientation
        Y.append(np.hstack([d.position, q]))
    T = np.tile(np.linspace(0.0, 1.0, demos[0].n_samples), (len(demos), 1))
    pm = ProMP(n_dims=7, n_weights_per_dim=N)
    pm.imitate(T, np.array(Y))
    return pm, ref


def promp_predict(fitted, demo):
    pm, ref = fitted
    q0, qg = demo.orientation[0], demo.orientation[-1]
    q0 = q0 if float(q0 @ ref) >= 0 else -q0
    qg = qg if float(qg @ q0) >= 0 else -qg
    cov = 1e-10 * np.eye(7)
    c = pm.condition_position(np.concatenate([demo.position[0], q0]), cov, t=0.0, t_max=1.0)
    c = c.condition_position(np.concatenate([demo.position[-1], qg]), cov, t=1.0, t_max=1.0)
    Y = c.mean_trajectory(np.linspace(0.0, 1.0, demo.n_samples))
    return Y[:, :3], Q.normalize(Y[:, 3:])


def run(tasks, folds):
    rows = []
    for task in tasks:
        demos = load(task)
        singles = [cdmp.fit(d, n_basis=N) for d in demos]
        res = {m: [] for m in ("cdmp dtw", "cdmp none", "ProMP", "single (median)")}
        secs = {m: [] for m in res}
        for i in folds:
            held, others = demos[i], [d for j, d in enumerate(demos) if j != i]
            for al in ("dtw", "none"):
                t0 = time.perf_counter()
                m = cdmp.fit(others, n_basis=N, align=al)
                secs[f"cdmp {al}"].append(time.perf_counter() - t0)
                res[f"cdmp {al}"].append(errors(*cdmp_predict(m, held), held))
            t0 = time.perf_counter()
            f = promp_fit(others)
            secs["ProMP"].append(time.perf_counter() - t0)
            res["ProMP"].append(errors(*promp_predict(f, held), held))
            e = np.array([errors(*cdmp_predict(singles[j], held), held) for j in range(9) if j != i])
            res["single (median)"].append(np.median(e, axis=0))
            secs["single (median)"].append(singles[0].fit_info["seconds"])
        for m in res:
            e = np.array(res[m])
            rows.append((task, m, *e.mean(axis=0), float(np.median(secs[m]))))
        print(f"  {task} done", file=sys.stderr, flush=True)
    return rows


def table(rows):
    out = ["| task | method | position RMSE (mm) | orientation RMSE (rad) | shape RMSE (mm) | fit time (s) |",
           "|---|---|---:|---:|---:|---:|"]
    for task, m, rp, ro, rs, s in rows:
        out.append(f"| {task} | {m} | {rp * 1e3:.1f} | {ro:.3f} | {rs * 1e3:.1f} | {s:.3f} |")
    methods = sorted({r[1] for r in rows}, key=[r[1] for r in rows].index)
    for m in methods:
        e = np.array([r[2:] for r in rows if r[1] == m])
        out.append(f"| **mean** | {m} | {e[:, 0].mean() * 1e3:.1f} | {e[:, 1].mean():.3f} | "
                   f"{e[:, 2].mean() * 1e3:.1f} | {np.median(e[:, 3]):.3f} |")
    return "\n".join(out)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    quick = "--quick" in argv
    tasks, folds = (["openbox"], [0, 4, 8]) if quick else (TASKS, range(9))
    if "--tasks" in argv:
        tasks = argv[argv.index("--tasks") + 1].split(",")
    rows = run(tasks, folds)
    print(table(rows))
    return rows


if __name__ == "__main__":
    main()

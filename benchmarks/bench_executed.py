"""Executed-motion benchmark: cdmp's online planner against a temporal-coupling DMP, TOPP-RA and Ruckig.

Run from the repository root::

    python benchmarks/bench_executed.py            # openbox, pouring, bottle2shelf (demo 0)
    python benchmarks/bench_executed.py --quick    # openbox only (smoke test, < 60 s)
    python benchmarks/bench_executed.py --out      # also write benchmarks/results/executed.json

Setup (the same for every method): RoboTasks9 demonstration ``index=0`` (10 s), ``cdmp.fit``
with N = 50, replayed twice as fast (time scale 0.5) from the demonstration's start to its
still goal, dt = 1 ms, limits ``|v| <= V`` (0.15 m/s), ``|a| <= A`` (0.5 m/s²) and, where a
method has one, ``|j| <= J`` (``--j-max``, 5 m/s³), all Euclidean norms of the linear motion.

Methods:

- ``cdmp temporal`` / ``cdmp qp``: ``cdmp.Planner(model, Limits(linear_velocity=V,
  linear_acceleration=A[, linear_jerk=J]), dt, filter=..., time_scale=0.5)``, stepped
  toward the goal (``linear_jerk`` only if this cdmp's ``Limits`` has it); ``cdmp speed_up 10``:
  the temporal mode with ``speed_up=10`` (it may run up to 10x faster than the time scale where
  the bounds leave room: the time-optimal motion along the DMP's path, planned ahead; without a
  jerk bound only, as cdmp refuses it with one);
- ``TC-DMP (ours)``: Dahlin & Karayiannidis' temporal coupling, OUR IMPLEMENTATION FROM THE
  PAPER (``baselines/temporal_coupling.py``), on a plain DMP with the cdmp model's position
  weights, per-axis box ``V/sqrt(3)``, ``A/sqrt(3)`` (the box inscribed in the ball). Its DMP is
  checked to equal cdmp's rollout under limits that never act (asserted, to 1e-6 m);
- ``TOPP-RA box`` / ``TOPP-RA norm``: time-optimal parameterisation (offline) of the
  unconstrained path, under the box ``V/sqrt(3)``, ``A/sqrt(3)``, and under the norms (velocity
  exact, acceleration ball relaxed to an outer 200-face polytope: a lower bound);
  ``TOPP-RA norm``'s completion time is the reference of the ``/TOPP`` column;
- ``Ruckig filter``: Ruckig (online, per axis ``V/sqrt(3)``, ``A/sqrt(3)``, ``J/sqrt(3)``) whose
  target each ms is the unconstrained DMP's position and velocity (velocity clipped to the box);
- ``unconstrained``: cdmp's rollout without limits (the reference path itself).

Metrics are computed on the EMITTED POSITIONS only (``benchmarks/baselines/metrics.py``):
finite differences at dt, the arm at rest before the first step; counts of steps above a
bound (Euclidean; "box": any axis above bound/sqrt(3)); the largest distance of an emitted
point to the polyline of the unconstrained rollout; completion = first time from which the
position stays within 1e-4 m of the goal (online runs stop 1 s after that); jerk peak and RMS;
per-step time (p50/p99, µs) of the online methods -- cdmp's compiled step vs Python/NumPy for
our TC-DMP; Ruckig's is its ``update`` alone (the DMP reference is precomputed).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from baselines.metrics import completion_index, executed_metrics  # noqa: E402
from baselines.offline_online import ruckig_filter, toppra_time_optimal  # noqa: E402
from baselines.temporal_coupling import PositionDMP, TemporalCoupling, check_against_cdmp, run_coupled  # noqa: E402

import cdmp  # noqa: E402

DATA = cdmp.io.data_dir() / "robotasks9"
RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "executed.json")
TASKS = ("openbox", "pouring", "bottle2shelf")
DT, KAPPA, N_BASIS, TOL = 0.001, 0.5, 50, 1e-4
S3 = np.sqrt(3.0)


def has_jerk() -> bool:
    return "linear_jerk" in cdmp.Limits.__dataclass_fields__


def run_planner(model, limits, filt, n_max, hold, **kw):
    """Step ``cdmp.Planner`` toward the still demonstration goal: ``(positions, per-step ns)``."""
    pl = cdmp.Planner(model, limits, dt=DT, filter=filt, time_scale=KAPPA, **kw)
    g, qg = model.goal_position, model.goal_orientation
    pl.reset(model.start_position, model.start_orientation)
    P, ns = np.empty((n_max, 3)), np.empty(n_max, dtype=np.int64)
    pc, inside, k = time.perf_counter_ns, 0, 0
    for k in range(n_max):
        t0 = pc()
        r = pl.step(g, qg)
        ns[k] = pc() - t0
        P[k] = r.position
        d = P[k] - g
        inside = inside + 1 if d @ d < TOL**2 else 0
        if inside >= hold:
            break
    return P[:k + 1], ns[:k + 1]


def run_task(task, a):
    demo = cdmp.Demonstration.from_robotasks(DATA / f"{task}.npy", index=0)
    model = cdmp.fit(demo, n_basis=N_BASIS, preset="paper")   # the baselines re-implement the paper's DMP
    V, A, J = a.v_max, a.a_max, a.j_max
    n_max, hold = int(round(a.horizon / DT)), int(round(a.hold / DT))
    g = model.goal_position
    # the unconstrained rollout, long enough to be within 1e-6 m of the goal: the reference path
    ref = model.rollout(time_scale=KAPPA, duration=a.horizon, dt=DT)
    k_path = completion_index(ref.position, g, 1e-6)
    k_path = ref.position.shape[0] - 1 if k_path is None else k_path
    path, vpath = ref.position[:k_path + 1], ref.velocity[:k_path + 1]
    check = check_against_cdmp(model, KAPPA, DT, KAPPA * model.tau_d * 1.5)   # asserts <= 1e-6 m
    kw = dict(linear_velocity=V, linear_acceleration=A)
    if has_jerk() and J:
        kw["linear_jerk"] = J
    limits = cdmp.Limits(**kw)
    runs, info = {}, dict(task=task, tc_check_m=check, path_end_s=k_path * DT, limits=kw)
    k_ref = completion_index(ref.position, g, TOL)
    runs["unconstrained"] = (ref.position[: (k_ref or 0) + hold + 1], None)
    variants = [("cdmp temporal", "temporal", {}), ("cdmp qp", "qp", {})]
    if "linear_jerk" not in kw:                  # speed_up is refused with a jerk bound
        variants.insert(1, ("cdmp speed_up 10", "temporal", {"speed_up": 10.0}))
    for name, filt, opts in variants:
        run_planner(model, limits, filt, 600, 10 ** 9, **opts)                # warm-up (compilation)
        gc.disable()
        runs[name] = run_planner(model, limits, filt, n_max, hold, **opts)
        gc.enable()
    gc.disable()
    P, tau, ns = run_coupled(PositionDMP(model, time_scale=KAPPA), TemporalCoupling(V / S3, A / S3), DT, n_max,
                             TOL, hold)
    gc.enable()
    runs["TC-DMP (ours)"] = (P, ns)
    info["tc_tau_max_s"] = float(tau.max())
    for name, norm in (("TOPP-RA box", False), ("TOPP-RA norm", True)):
        v, acc = (V, A) if norm else (V / S3, A / S3)
        P, T, solve, over = toppra_time_optimal(path, vpath, DT, v, acc, DT, norm=norm, n_grid=a.grid)
        runs[name] = (np.vstack([P, np.repeat(P[-1:], hold, axis=0)]), None)
        info[f"{name} duration_s"], info[f"{name} solve_s"] = T, solve
        if over is not None:
            info["TOPP-RA norm polytope overshoot"] = over
    if J:
        gc.disable()
        runs["Ruckig filter"] = ruckig_filter(path, vpath, V / S3, A / S3, J / S3, DT, n_max, TOL, hold)
        gc.enable()
    rows = {}
    for name, (P, ns) in runs.items():
        rows[name] = executed_metrics(P, DT, path, g, V, A, J or None, ns, TOL)
    t_lb = rows["TOPP-RA norm"]["t_complete"]
    for m in rows.values():
        m["ratio_topp"] = None if (m["t_complete"] is None or not t_lb) else m["t_complete"] / t_lb
    return info, rows


def _f(x, fmt):
    return "n/c" if x is None else format(x, fmt)


def print_table(info, rows, a):
    J = a.j_max
    print(f"\n{info['task']}: V = {a.v_max} m/s, A = {a.a_max} m/s², J = {J or '-'} m/s³ "
          f"(cdmp limits: {', '.join(info['limits'])}); TC-DMP vs cdmp rollout "
          f"{info['tc_check_m']:.1e} m; TC max tau {info['tc_tau_max_s']:.2f} s; "
          f"TOPP-RA norm polytope overshoot x{info.get('TOPP-RA norm polytope overshoot', float('nan')):.4f}")
    print(f"{'method':<16} {'max|v|':>7} {'#v>V':>6} {'box':>5} {'max|a|':>8} {'#a>A':>6} {'box':>5} "
          f"{'max|j|':>9} {'rms j':>7} {'#j>J':>6} {'box':>5} {'dev mm':>7} {'T s':>7} {'/TOPP':>6} "
          f"{'p50 µs':>7} {'p99 µs':>7}  box x (v/a/j)")
    for name, m in rows.items():
        print(f"{name:<16} {m['v_max']:7.4f} {m['v_viol']:6d} {m['v_viol_box']:5d} {m['a_max']:8.3f} "
              f"{m['a_viol']:6d} {m['a_viol_box']:5d} {m['j_max']:9.1f} {m['j_rms']:7.2f} "
              f"{_f(m.get('j_viol'), '6d') if J else '     -'} {_f(m.get('j_viol_box'), '5d') if J else '    -'} "
              f"{m['path_dev'] * 1e3:7.3f} {_f(m['t_complete'], '7.3f')} {_f(m['ratio_topp'], '6.2f')} "
              f"{_f(m.get('us_p50'), '7.1f') if 'us_p50' in m else '      -'} "
              f"{_f(m.get('us_p99'), '7.1f') if 'us_p99' in m else '      -'}  "
              f"{m['v_box_ratio']:.7f}/{m['a_box_ratio']:.3f}/{m.get('j_box_ratio', float('nan')):.3f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="openbox only, shorter hold (smoke test)")
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS + ("pan2stove", "scoop", "wineglass"))
    ap.add_argument("--v-max", type=float, default=0.15)
    ap.add_argument("--a-max", type=float, default=0.5)
    ap.add_argument("--j-max", type=float, default=5.0, help="m/s³; 0: no jerk bound (and no Ruckig row)")
    ap.add_argument("--horizon", type=float, default=60.0, help="s, longest online run")
    ap.add_argument("--hold", type=float, default=1.0, help="s within 1e-4 m of the goal before an online run stops")
    ap.add_argument("--grid", type=int, default=4000, help="TOPP-RA grid points")
    ap.add_argument("--out", nargs="?", const=RESULTS, default=None, help=f"write JSON (default path {RESULTS})")
    a = ap.parse_args(argv)
    if a.quick:
        a.tasks, a.hold, a.grid, a.horizon = ["openbox"], 0.2, 2000, 40.0
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# executed-motion benchmark: N = {N_BASIS}, time scale {KAPPA}, dt = {DT * 1e3:g} ms; "
          f"cdmp Limits has linear_jerk: {has_jerk()}; load {load:.2f}; numpy {np.__version__}")
    out = []
    t0 = time.perf_counter()
    for task in a.tasks:
        info, rows = run_task(task, a)
        print_table(info, rows, a)
        out.append(dict(info=info, rows=rows))
    print(f"\n({time.perf_counter() - t0:.0f} s)  #: steps above the Euclidean bound (1e-9 relative); box: steps "
          "with an axis above bound/sqrt(3), box x: largest axis value over bound/sqrt(3); dev: max distance to the unconstrained path; T: completion "
          "(within 1e-4 m and staying); /TOPP: T over TOPP-RA norm's T (n/c: not completed)")
    if a.out:
        os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
        with open(a.out, "w") as fh:
            json.dump(dict(settings=dict(v_max=a.v_max, a_max=a.a_max, j_max=a.j_max, dt=DT, time_scale=KAPPA,
                                         n_basis=N_BASIS, tasks=a.tasks, hold=a.hold, grid=a.grid),
                           results=out), fh, indent=1)
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()

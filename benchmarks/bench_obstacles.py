"""Obstacle avoidance: cdmp's barrier filter against movement_primitives' coupling term (issue #17).

``python benchmarks/bench_obstacles.py [--quick]`` (deps: ``pip install '.[bench]'``).

RoboTasks9 demo 0 of openbox / pouring / bottle2shelf (4 s, N = 10), dt = 1 ms, limits 0.25 m/s,
2 m/s². Scenarios: one sphere (r = 2 cm) on the unconstrained path at half its length; eight spheres
(r = 1 cm) spread along it. Methods:

- ``cdmp qp``: :class:`cdmp.Planner` with ``obstacles=`` (barrier constraints in the filter);
- ``mp coupling``: movement_primitives 0.9.1 ``DMP`` (3-D positions, same N, ``int_dt = dt``) with
  ``CouplingTermObstacleAvoidance3D`` (Hoffmann et al. 2009 / Ijspeert et al. 2013, its defaults
  gamma = 1000, beta = 20/pi), one term per sphere centre, summed; it knows no radius.

Figures, from the emitted positions: collisions (samples inside a sphere), the smallest clearance
(m, negative: inside), path deviation (largest distance to the unconstrained path, mm), completion
time (from then on within 1 mm of the goal, s; "-" if never), and the per-step time p50 / p99 (µs);
for cdmp also the share of steps that ran the obstacle QP (the others took the fast path) and those
steps' own p50 / p99, and how many of them the closed-form active-set candidates answered without a
QP solve (``cdmp.online.obstacle_active``).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

import cdmp

TASKS = ("openbox", "pouring", "bottle2shelf")
DT = 0.001
LIMITS = cdmp.Limits(linear_velocity=0.25, angular_velocity=1.0, linear_acceleration=2.0)


def data(task):
    return os.path.join(os.environ.get("CDMP_DATA", os.path.join(os.path.dirname(__file__), "..", "..", "shared",
                                                                   "data")), "robotasks9", f"{task}.npy")


def scenarios(path):
    n = len(path)
    yield "1 sphere", [cdmp.Sphere(path[n // 2], 0.02)]
    yield "8 spheres", [cdmp.Sphere(path[int((0.2 + 0.6 * j / 7) * n)], 0.01) for j in range(8)]


def metrics(P, obs, ref, goal, dt, ts, qp=None):
    clr = np.min([o.clearance(P) for o in obs], axis=0)
    d = np.min(np.linalg.norm(P[:, None, :] - ref[None, ::10, :], axis=2), axis=1)
    e = np.linalg.norm(P - goal, axis=1)
    out = np.flatnonzero(e > 1e-3)
    done = None if e[-1] > 1e-3 else (0.0 if out.size == 0 else (out[-1] + 1) * dt)
    ts = np.asarray(ts) * 1e6
    out = {"collisions": int(np.count_nonzero(clr < 0)), "min_clearance": float(clr.min()),
           "deviation_mm": float(d.max() * 1e3), "completion": done,
           "p50": float(np.median(ts)), "p99": float(np.percentile(ts, 99))}
    if qp is not None and qp.any():
        out.update(qp_share=float(qp.mean()), qp_p50=float(np.median(ts[qp])), qp_p99=float(np.percentile(ts[qp], 99)))
    return out


def run_cdmp(model, obs, n):
    pl = cdmp.Planner(model, LIMITS, dt=DT, obstacles=obs)
    pl.reset(model.start_position, model.start_orientation)
    P, ts, qp = np.empty((n, 3)), [], np.zeros(n, bool)
    g, qg = model.goal_position, model.goal_orientation
    of = pl.obstacle_filter
    for k in range(n):
        q0 = of.qp_steps
        t0 = time.perf_counter()
        r = pl.step(g, qg)
        ts.append(time.perf_counter() - t0)
        P[k], qp[k] = r.position, of.qp_steps > q0
    return P, ts, qp, pl


class _Sum:
    def __init__(self, terms):
        self.terms = terms

    def coupling(self, y, yd):
        cd, cdd = np.zeros(3), np.zeros(3)
        for t in self.terms:
            a, b = t.coupling(y, yd)
            cd, cdd = cd + a, cdd + b
        return cd, cdd


def run_mp(demo, obs, n, tau):
    from movement_primitives.dmp import DMP, CouplingTermObstacleAvoidance3D
    dmp = DMP(n_dims=3, execution_time=tau, dt=DT, n_weights_per_dim=10, int_dt=DT)
    dmp.imitate(demo.t, demo.position)
    dmp.configure(start_y=demo.position[0], goal_y=demo.position[-1])
    ct = _Sum([CouplingTermObstacleAvoidance3D(o.center) for o in obs])
    y, yd = demo.position[0].copy(), np.zeros(3)
    P, ts = np.empty((n, 3)), []
    for k in range(n):
        t0 = time.perf_counter()
        y, yd = dmp.step(y, yd, coupling_term=ct)
        ts.append(time.perf_counter() - t0)
        P[k] = y
    return P, ts


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one demo, shorter runs")
    args = ap.parse_args(argv)
    tasks = TASKS[:1] if args.quick else TASKS
    rows = []
    for task in tasks:
        demo = cdmp.Demonstration.from_robotasks(data(task), index=0, duration=4.0)
        model = cdmp.fit(demo, n_basis=10)
        n = int(round((model.tau_d + (1.0 if args.quick else 3.0)) / DT))
        ref = model.rollout(dt=DT).position
        for name, obs in scenarios(ref):
            P, ts, qp, pl = run_cdmp(model, obs, n)
            m = metrics(P, obs, ref, model.goal_position, DT, ts, qp)
            of = pl.obstacle_filter
            m["active"] = f"{of.active_steps} / {of.qp_steps}"
            rows.append((task, name, "cdmp qp", m, of.blocked_steps))
            P, ts = run_mp(demo, obs, n, model.tau_d)
            rows.append((task, name, "mp coupling", metrics(P, obs, ref, demo.position[-1], DT, ts), None))
    print(f"# obstacles benchmark{' (quick)' if args.quick else ''}: {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}, Python {sys.version.split()[0]}\n")
    print("| demo | obstacles | method | collisions | min clearance (mm) | deviation (mm) | completion (s) | "
          "p50 / p99 µs | blocked steps | QP steps | QP steps p50 / p99 µs | closed form / QP steps |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for task, name, meth, m, blk in rows:
        c = "-" if m["completion"] is None else f"{m['completion']:.2f}"
        q = (f"{m['qp_share'] * 100:.0f} % | {m['qp_p50']:.1f} / {m['qp_p99']:.1f} | {m['active']}" if "qp_share" in m
             else " | | ")
        print(f"| {task} | {name} | {meth} | {m['collisions']} | {m['min_clearance'] * 1e3:.2f} | "
              f"{m['deviation_mm']:.1f} | {c} | {m['p50']:.1f} / {m['p99']:.1f} | {'' if blk is None else blk} | {q} |")
    return rows


if __name__ == "__main__":
    main()

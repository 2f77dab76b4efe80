"""Step times and fallback counts of obstacles with the arm in the planner's loop.

``python benchmarks/bench_robot_obstacles.py [--rounds N] [--trials N]``: the Panda on RoboTasks9
``bottle2shelf`` (demo 0 on a 3 s grid, N = 20, placed at home; 5 s at 1 ms), the scenes of
tests/test_robot_obstacles.py; every ``Planner.step`` timed with ``time.thread_time`` (CPU time
of this thread: preemption by other processes is not counted, their cache effects are). Scenes
run interleaved, ``--rounds`` times (default 3); per scene the median over rounds of each run's
p50 / p99, and the counts of the joint stage (steps with the rows on, step-3 steps, keep-out
fallbacks, steps without an anchor meeting the rows, reported steps) and the smallest clearance
of FK(q) (the same every round: the runs are deterministic). ``--trials N`` first runs the
seeded trials of tests/test_robot_obstacles.py with a sphere each (both arms; ~1 s per trial).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

import cdmp
from cdmp.online.robot import Robot, place_demonstration

DT = 0.001
DATA = Path(os.environ.get("CDMP_DATA", Path(__file__).resolve().parents[1] / "data"))


def scenes():
    robot = Robot.load("panda")
    d = cdmp.Demonstration.from_robotasks(DATA / "robotasks9" / "bottle2shelf.npy", 0)
    d = cdmp.Demonstration(d.t * (3.0 / d.duration), d.position, d.orientation)
    model = cdmp.fit(place_demonstration(d, robot, anchor="start", orientation="keep"), n_basis=20)
    ref = model.rollout(dt=DT, duration=model.tau_d)
    mid = 0.5 * (model.start_position + model.goal_position)
    pm = ref.position[int(np.argmin(np.linalg.norm(ref.position - mid, axis=1)))]
    speed = cdmp.Limits(0.25, 1.0)
    accel = cdmp.Limits(0.25, 1.0, 1.0, 4.0)
    jacc = cdmp.Limits(0.25, 1.0, 1.0, 4.0, joint_acceleration=2.0)
    vl = robot.velocity_limits.copy()
    vl[4] = 0.5 * 1.05                      # joint 5 at half of its peak next to the sphere
    slow = robot.with_limits(velocity_limits=vl)
    top, ends = ref.position[:, 2].max(), max(model.start_position[2], model.goal_position[2])
    vl3 = robot.velocity_limits.copy()
    vl3[3] = 0.5 * 0.551                    # joint 4 at half of its peak along the ceiling
    side = np.array([-0.9930898, -0.1173567, 0.0])
    out = {
        "no obstacles, accel": (robot, accel, None),
        "sphere, speed only": (robot, speed, [cdmp.Sphere(pm, 0.04)]),
        "sphere, accel": (robot, accel, [cdmp.Sphere(pm, 0.04)]),
        "sphere, accel + joint accel 2": (robot, jacc, [cdmp.Sphere(pm, 0.04)]),
        "moving sphere 0.1 m/s, accel": (robot, accel, [cdmp.Sphere(pm - side * 0.1 * 1.5, 0.03, velocity=side * 0.1)]),
        "sphere, accel, joint 5 at half": (slow, accel, [cdmp.Sphere(pm, 0.04)]),
        "ceiling, speed, joint 4 at half": (robot.with_limits(velocity_limits=vl3), speed,
                                            [cdmp.HalfSpace([0, 0, 1.0], 0.5 * (top + ends))]),
    }
    return model, out


def run(model, robot, limits, shapes, seconds=5.0):
    planner = cdmp.Planner(model, limits=limits, dt=DT, robot=robot, obstacles=shapes)
    planner.reset(model.start_position, model.start_orientation)
    g, qg = model.goal_position, model.goal_orientation
    n = int(round(seconds / DT))
    ts, clr, feas = np.empty(n), np.empty(n), 0
    clock = time.thread_time
    for k in range(n):
        t0 = clock()
        ref = planner.step(g, qg)
        ts[k] = clock() - t0
        clr[k] = ref.obstacle_clearance
        feas += not ref.feasible
    js = planner.joint_stage
    counts = [getattr(js, k, 0) for k in ("n_row_steps", "n_segment", "n_keep_out", "n_unsafe")]
    return (np.percentile(ts, 50) * 1e6, np.percentile(ts, 99) * 1e6, *counts, feas, float(clr.min()),
            float(np.linalg.norm(ref.position - g)))


def trials(n: int) -> None:
    """The seeded trials of tests/test_robot_obstacles.py with a sphere each: collisions, bounds,
    reported steps, keep-out fallbacks, goals reached (within 2 mm, of the trials whose goal is
    outside the sphere)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_robot_loop import trial_models
    from test_robot_obstacles import check_sphere_trial, sphere_trials
    robots = {k: Robot.load(k) for k in ("panda", "ur5")}
    tot = dict(trials=0, collided=0, over_a_bound=0, reported=0, keep_out_fallbacks=0, reached=0)
    worst = np.inf
    t0 = time.perf_counter()
    for i, model, robot, limits, U, kw, shape in sphere_trials(robots, trial_models(robots), n):
        c, v, rep, ko, err, _ = check_sphere_trial(model, robot, limits, U, kw, shape)
        tot["trials"] += 1
        tot["collided"] += c < -1e-12
        tot["over_a_bound"] += sum(v.values()) > 0
        tot["reported"] += rep > 0
        tot["keep_out_fallbacks"] += ko > 0
        tot["reached"] += err <= 2e-3
        worst = min(worst, c)
        if c < -1e-12 or sum(v.values()) or rep or ko:
            print(f"trial {i} ({robot.name}): clearance {c:.3g} m, {v}, {rep} reported, {ko} fallbacks")
    print(f"{tot}; smallest clearance {worst:.3g} m; {time.perf_counter() - t0:.0f} s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--trials", type=int, default=0,
                    help="also run N seeded trials with a sphere (tests/test_robot_obstacles.sphere_trials)")
    args = ap.parse_args(argv)
    if args.trials:
        trials(args.trials)
    model, sc = scenes()
    res = {k: [] for k in sc}
    for _ in range(args.rounds):
        for k, (robot, limits, shapes) in sc.items():
            res[k].append(run(model, robot, limits, shapes))
    print(f"load average {os.getloadavg()[0]:.2f}; {args.rounds} rounds; medians of p50 / p99")
    print("| scene | p50 µs | p99 µs | rows on | step 3 | keep-out fallback | no anchor | reported | "
          "min clearance (mm) | final error (mm) |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for k, rows in res.items():
        a = np.array(rows)
        last = rows[-1]
        clr = "-" if not np.isfinite(last[7]) else f"{last[7] * 1e3:.4f}"
        print(f"| {k} | {np.median(a[:, 0]):.1f} | {np.median(a[:, 1]):.1f} | {last[2]} | {last[3]} | {last[4]} | "
              f"{last[5]} | {last[6]} | {clr} | {last[8] * 1e3:.2g} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

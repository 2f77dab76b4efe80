"""Step time of the planner with the arm in its loop (``cdmp.Planner(..., robot=panda)``) at 1 kHz.

Targets (issue #15): p50 <= 40 us, p99 <= 100 us on the Panda, stated next to the plain planner's
(the same model, limits and goal stream, in the same process). RoboTasks9 pouring demo 0 placed
at the Panda's home pose (N = 30), goal on a conveyor (5 cm/s along x for 2 s), 20 s of 1 ms
steps; every ``Planner.step`` call is timed with ``time.perf_counter_ns`` (gc disabled).

Rows: the plain planner; the robot planner with the URDF limits; with the joint the plan drives
fastest limited to half of what it needs (the joint box binds: ``box`` steps); and, to compare
the solvers, the UR5 (not redundant) replaying the demo 3.3x faster with its joint velocity
limits at 0.3x (0.25 m/s, 1 rad/s, 1 m/s², 2 rad/s²), where a Cartesian bound and the joint box
bind together on many steps (step 3 of :mod:`cdmp.online.robot_step`), for each ``joint_solver``
(DAQP called directly, ProxQP and OSQP through ``qpsolvers``, or no QP: the segment from an
anchor) and ``box_solver`` (DAQP, or the NumPy active set :func:`cdmp.online.dense_qp.box_qp`).
"miss" is the mean ``|S(q') - t|`` (m/s) on those steps: how far the exactly feasible answer is
from the Cartesian filter's twist (lower is closer to the QP's optimum).

``--trials N`` runs the first N seeded trials of issue #15's item 3 instead (the generator of
tests/test_robot_loop.py: both arms, moving and turning goals, random Cartesian, joint velocity
and joint acceleration bounds; the first 100 are the test's) and counts the samples over each
bound, the steps reported infeasible and the trials with either.

Run from the repository root: ``python benchmarks/bench_robot_loop.py [--steps N] [--trials N]``.
"""

import argparse
import gc
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import cdmp
from cdmp.online.robot import Robot, place_demonstration

DATA = cdmp.io.data_dir() / "robotasks9" / "pouring.npy"
DT = 0.001
LIMITS = cdmp.Limits(linear_velocity=0.25, angular_velocity=1.0, linear_acceleration=1.0, angular_acceleration=5.0)
TIGHT = cdmp.Limits(linear_velocity=0.25, angular_velocity=1.0, linear_acceleration=1.0, angular_acceleration=2.0)


def goal_stream(model, steps):
    t = np.arange(steps) * DT
    U = model.goal_sequence(t, model.goal_position, model.goal_orientation, np.array([0.05, 0.0, 0.0]),
                            np.zeros(3), 2.0, DT)
    G = model.structure.goal
    return [G.split(U[:, k]) for k in range(steps)]


def run(model, goals, limits, robot=None, q0=None, **kw):
    """Per-step times (s), statuses and twist misses of one run."""
    p = cdmp.Planner(model, limits=limits, dt=DT, filter="qp", robot=robot, **kw)
    if robot is None:
        p.reset(model.start_position, model.start_orientation)
    else:
        p.reset(joint_position=q0)
    n = len(goals)
    out, status, miss, qd = np.empty(n), [], np.zeros(n), []
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for k, u in enumerate(goals):
            c = clock()
            ref = p.step(u["position"], u["orientation"], u["velocity"], u["angular_velocity"])
            out[k] = clock() - c
            if robot is not None:
                js = p.joint_stage
                status.append(js.info.status)
                miss[k] = float(np.linalg.norm(js.executed_twist - p._t6))
                qd.append(ref.joint_velocity)
    finally:
        gc.enable()
    final = float(np.linalg.norm(ref.position - goals[-1]["position"]))
    return {"t": out * 1e-9, "status": np.array(status), "miss": miss, "qd": np.array(qd), "final": final,
            "planner": p}


def row(name, r, mask=None, note=""):
    t = r["t"] if mask is None else r["t"][mask]
    if t.size == 0:
        return f"| {name} | - | - | - | 0 | {note} |"
    return (f"| {name} | {np.percentile(t, 50) * 1e6:.1f} | {np.percentile(t, 99) * 1e6:.1f} | "
            f"{t.max() * 1e6:.0f} | {t.size} | {note} |")


def trials(n):
    """The first ``n`` seeded trials of tests/test_robot_loop.py: violations and reported steps."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_robot_loop import FK_TOL, check_trial, seeded_trials, trial_models
    robots = {k: Robot.load(k) for k in ("panda", "ur5")}
    models = trial_models(robots)
    total, bad, reported, unfinite, mismatch, c = {}, [], 0, 0, 0, time.perf_counter()
    for i, model, robot, limits, U, kw in seeded_trials(robots, models, n):
        v, n_rep, finite, (ep, eo), _ = check_trial(model, robot, limits, U, **kw)
        for k, m in v.items():
            total[k] = total.get(k, 0) + m
        reported += n_rep
        unfinite += not finite
        mismatch += ep > FK_TOL or eo > FK_TOL
        if sum(v.values()) or n_rep:
            bad.append(i)
            print(f"trial {i} ({robot.name}): {dict((k, m) for k, m in v.items() if m)}, {n_rep} steps reported; "
                  f"{limits}", flush=True)
    print(f"\n{n} seeded trials in {time.perf_counter() - c:.0f} s: samples over a bound {sum(total.values())} "
          f"({total}), steps reported infeasible {reported}, trials with either {len(bad)} {bad}, "
          f"non-finite {unfinite}, FK mismatch > {FK_TOL:g}: {mismatch}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--trials", type=int, default=0, help="run N seeded trials of item 3 instead")
    args = ap.parse_args()
    if args.trials:
        trials(args.trials)
        return
    warnings.filterwarnings("ignore", module="qpsolvers")      # OSQP's sparse conversions, its statuses
    panda = Robot.load("panda")
    demo = cdmp.Demonstration.from_robotasks(DATA, index=0)
    model = cdmp.fit(place_demonstration(demo, panda), n_basis=30)
    goals = goal_stream(model, args.steps)
    q0 = panda.inverse_kinematics(model.start_position, model.start_orientation)
    print(f"# bench_robot_loop: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.2f}; {args.steps} steps of {DT * 1e3:g} ms, Panda, pouring (N = 30)")
    run(model, goals[:2000], LIMITS)                  # warm-up: compile / load the functions
    run(model, goals[:2000], LIMITS, panda, q0)
    lines = ["| run | p50 µs | p99 µs | max µs | steps | note |", "|---|---:|---:|---:|---:|---|"]
    plain = run(model, goals, LIMITS)
    lines.append(row("plain Planner (no robot)", plain, note=f"filter acted {plain['planner'].filter_steps}"))
    free = run(model, goals, LIMITS, panda, q0)
    lines.append(row("Planner(robot=panda), URDF limits", free,
                     note=f"joint QP binding on {np.count_nonzero(free['status'] != 'free')} steps; "
                          f"final error {free['final']:.1e} m"))
    ratio = np.abs(free["qd"]).max(axis=0) / panda.velocity_limits
    j = int(np.argmax(ratio))
    vl = panda.velocity_limits.copy()
    vl[j] *= 0.5 * ratio[j]
    slow = panda.with_limits(velocity_limits=vl)
    half = run(model, goals, LIMITS, slow, q0)
    box = half["status"] != "free"
    lines.append(row(f"joint {j + 1} limit at half of the need: all steps", half,
                     note=f"final error {half['final']:.1e} m"))
    lines.append(row("... steps with the joint box binding", half, box))
    print("\n".join(lines))
    # the solvers' comparison: the UR5 (not redundant), the demo on a 3 s grid (peak 1.3 m/s asked),
    # joint velocity limits at 0.3x, where a Cartesian bound and the joint box often bind together
    ur5 = Robot.load("ur5")
    fast = cdmp.Demonstration(demo.t * (3.0 / demo.duration), demo.position, demo.orientation)
    m5 = cdmp.fit(place_demonstration(fast, ur5, anchor="middle", orientation="home"), n_basis=30)
    g5 = goal_stream(m5, min(args.steps, 6000))
    q5 = ur5.inverse_kinematics(m5.start_position, m5.start_orientation)
    slow5 = ur5.with_limits(velocity_limits=0.3 * ur5.velocity_limits)
    print("\nSolvers of the joint QP: UR5, pouring on a 3 s grid (middle at home, tool at the home "
          f"orientation), joint velocity limits 0.3x, {TIGHT.to_dict()}, {len(g5)} steps; step 3 = a "
          "Cartesian bound and the joint box bind together:\n")
    lines = ["| joint_solver / box_solver | all p50 µs | all p99 µs | box steps | box p50 µs | step-3 steps | "
             "step-3 p50 µs | step-3 p99 µs | infeasible | miss (m/s) | final error (m) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for js, bs in (("daqp", "daqp"), ("daqp", "active-set"), ("proxqp", "daqp"), ("osqp", "daqp"),
                   ("segment", "daqp")):
        r = run(m5, g5, TIGHT, slow5, q5, joint_solver=js, box_solver=bs)
        st = r["status"]
        m3 = (st == "segment") | (st == "infeasible")
        mb = st == "box"
        p = lambda x, q: np.percentile(x, q) * 1e6 if x.size else float("nan")  # noqa: E731
        lines.append(f"| {js} / {bs} | {p(r['t'], 50):.1f} | {p(r['t'], 99):.1f} | {mb.sum()} | "
                     f"{p(r['t'][mb], 50):.1f} | {m3.sum()} | {p(r['t'][m3], 50):.1f} | {p(r['t'][m3], 99):.1f} | "
                     f"{np.count_nonzero(st == 'infeasible')} | {r['miss'][m3].mean() if m3.any() else 0:.2e} | "
                     f"{r['final']:.1e} |")
    print("\n".join(lines))


if __name__ == "__main__":
    main()

"""Per-step latency of the joint-space filter on the Panda (target: p50 <= 60 us).

Replays the states of a real execution (RoboTasks9 pouring toward a conveyor goal, 1 ms steps,
|v| <= 0.25 m/s, |w| <= 1 rad/s, the Panda's joint limits) and times each call of
``JointFilter.step(q, twist_ref, pose_ref)`` (Pinocchio FK + Jacobian, pose feedback, the QP)
with ``time.perf_counter_ns``. Baselines in the same process: the Pinocchio kinematics alone
and the same steps with every QP sent through OSQP (no unconstrained shortcut). Also timed: a
run with one joint's velocity limit halved (active-set box QP) and one with Cartesian bounds
below the plan's peaks (OSQP).

Run from the repository root: ``python benchmarks/bench_robot.py``.
"""

import gc
import os
import platform
import time

import numpy as np

import cdmp
from cdmp.online.execution import execute
from cdmp.online.joint_filter import JointFilter
from cdmp.online.robot import Robot, place_demonstration

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = str(cdmp.io.data_dir() / "robotasks9" / "pouring.npy")
DT = 0.001
LIMITS = cdmp.Limits(linear_velocity=0.25, angular_velocity=1.0)
REPEATS = 2


def replay(filt, rep, ref):
    """Per-call times (s) of filt.step over the recorded states of an execution."""
    ori = ref.orientation is not None
    tw = np.hstack([ref.velocity, ref.angular_velocity])
    out = np.empty(rep.t.size)
    active = np.zeros(rep.t.size, dtype=bool)
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for _ in range(REPEATS):
            for k in range(rep.t.size):
                q, t, pose = rep.q[k], tw[k], (ref.position[k], ref.orientation[k] if ori else None)
                c = clock()
                filt.step(q, t, pose)
                out[k] = clock() - c
                active[k] = filt.info.active
    finally:
        gc.enable()
    return out * 1e-9, active


def time_kinematics(robot, qs):
    out = np.empty(len(qs))
    clock = time.perf_counter_ns
    for k, q in enumerate(qs):
        c = clock()
        robot.kinematics(q)
        out[k] = clock() - c
    return out * 1e-9


def row(name, s, note=""):
    us = np.asarray(s) * 1e6
    print(f"| {name:<62} | {np.percentile(us, 50):8.1f} | {np.percentile(us, 99):8.1f} | "
          f"{us.size:7d} | {note}")


def main():
    robot = Robot.load("panda")
    demo = cdmp.Demonstration.from_robotasks(DATA, index=0)
    model = cdmp.fit(place_demonstration(demo, robot), n_basis=30)
    ref = model.rollout(goal_velocity=[0.05, 0, 0], goal_motion_duration=2.0, duration=20.0, dt=DT)
    nominal = execute(robot, ref, limits=LIMITS)
    j = int(np.argmax(nominal.peak_joint_velocity_ratio))
    vl = robot.velocity_limits.copy()
    vl[j] *= 0.5 * nominal.peak_joint_velocity_ratio[j]
    slow = robot.with_limits(velocity_limits=vl)
    limited = execute(slow, ref, limits=LIMITS, q0=nominal.q[0])

    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}, "
          f"{os.cpu_count()} cores; {ref.t.size} steps of {DT * 1e3:g} ms; times in us")
    print(f"| {'per call':<62} | {'p50':>8} | {'p99':>8} | {'calls':>7} | note")
    print(f"|{'-' * 64}|{'-' * 10}|{'-' * 10}|{'-' * 9}|------")
    row("baseline: Pinocchio FK + frame Jacobian (robot.kinematics)", time_kinematics(robot, nominal.q))
    s, a = replay(JointFilter(robot, DT, LIMITS), nominal, ref)
    row("JointFilter.step, nominal run (Panda limits)", s, f"{a.mean() * 100:.1f}% steps with a limit active")
    s, a = replay(JointFilter(slow, DT, LIMITS), limited, ref)
    row(f"JointFilter.step, joint {j + 1} limit halved: all steps", s,
        f"{a.mean() * 100:.1f}% steps with a limit active")
    row(f"JointFilter.step, joint {j + 1} limit halved: active steps only", s[a],
        "joint bounds only: exact active-set box QP")
    cart = cdmp.Limits(0.7 * ref.speed.max(), 0.7 * ref.angular_speed.max())
    lagging = execute(robot, ref, limits=cart, q0=nominal.q[0])
    s, a = replay(JointFilter(robot, DT, cart), lagging, ref)
    row("JointFilter.step, Cartesian bounds at 70% of the peaks: all", s,
        f"{a.mean() * 100:.1f}% steps with a limit active")
    row("JointFilter.step, Cartesian bounds at 70%: active steps only", s[a],
        "OSQP update + warm-started solve")
    s, a = replay(JointFilter(robot, DT, LIMITS, fast_path=False), nominal, ref)
    row("JointFilter.step, nominal run, every step through OSQP", s, "fast_path=False")
    per = nominal.seconds / ref.t.size
    fallbacks = nominal.fallbacks + limited.fallbacks + lagging.fallbacks
    print(f"\nexecute(): whole loop {nominal.seconds:.2f} s for {ref.t.size} steps "
          f"({per * 1e6:.1f} us per step incl. bookkeeping); {fallbacks} solver fallbacks")


if __name__ == "__main__":
    main()

"""Sequences of primitives: executed without stopping (cdmp.Sequence) against stop-and-go.

For each pair ``A -> B`` of RoboTasks9 tasks (demonstration 0 of each, cm -> m, 10 s, N = 20),
segment 0 is A's primitive from A's demonstrated start to B's demonstrated start pose (the
intermediate goal), segment 1 is B's primitive to B's demonstrated goal. Both modes run the same
``cdmp.Sequence`` through ``cdmp.Planner`` at dt = 1 ms with the same bounds (0.25 m/s, 1 rad/s,
1 m/s², 5 rad/s², 20 m/s³, 100 rad/s³); "stop-and-go" sets ``stop=True`` (segment 0 waits at rest
at the intermediate goal), "sequence" switches within ``switch_radius`` / ``switch_angle``.

Every figure is read from the emitted poses (finite differences; at rest before the first step):
total time (until the pose stays within 1 mm and 1e-3 rad of the final goal), the switch time and
the speed there, the lowest speed within 1 s of the switch, the closest approach to the intermediate goal ("pass"), the peak linear and
angular acceleration within 0.1 s of the switch, the peak jerk over the whole motion, and the
steps over any bound (relative 1e-9 plus the rounding of a difference of positions).

With ``--robot`` the comparison runs with a Franka Emika Panda (example-robot-data) in the
planner's loop (``robot=``, the demonstrations in its base frame as recorded, plus a joint
acceleration bound of ``JOINT_ACCELERATION``): the emitted pose is FK of the emitted joints, and
the joint velocities and accelerations are read from the emitted joint positions as well.

Run (from the repository root)::

    python benchmarks/bench_sequence.py            # 4 pairs, the comparison and the radius sweep (~2 min)
    python benchmarks/bench_sequence.py --quick    # one pair, the comparison only
    python benchmarks/bench_sequence.py --robot    # 4 pairs, the comparison with the arm in the loop
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
import warnings

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import cdmp  # noqa: E402
from cdmp import quaternion as Q  # noqa: E402
from cdmp.io import data_dir  # noqa: E402
from cdmp.online.sequence import SWITCH_ANGLE, SWITCH_RADIUS  # noqa: E402

PAIRS = [("pan2stove", "pouring"), ("matfolding", "bottle2shelf"), ("obstaclerotate", "bottle2shelf"),
         ("wineglass", "pouring")]
LIMITS = cdmp.Limits(linear_velocity=0.25, angular_velocity=1.0, linear_acceleration=1.0,
                     angular_acceleration=5.0, linear_jerk=20.0, angular_jerk=100.0)
DT, N, WINDOW = 0.001, 20, 0.1
#: rad/s², every joint, with --robot
JOINT_ACCELERATION = 2.0
EPS = np.finfo(float).eps


def models_of(a, b):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cdmp.CdmpWarning)
        demos = [cdmp.Demonstration.from_robotasks(data_dir() / "robotasks9" / f"{t}.npy", index=0) for t in (a, b)]
    return [cdmp.fit(d, n_basis=N) for d in demos]


def run(models, stop, radius=SWITCH_RADIUS, angle=SWITCH_ANGLE, seconds=45.0, robot=None):
    """Emitted positions, orientations, the planner and the wall time of one sequence (with a
    robot: ``planner.joints`` holds the emitted joint positions)."""
    ma, mb = models
    goals = [(mb.start_position, mb.start_orientation), (mb.goal_position, mb.goal_orientation)]
    seq = cdmp.Sequence(models, goals, stop=stop, switch_radius=radius, switch_angle=angle)
    if robot is None:
        planner = cdmp.Planner(seq, limits=LIMITS, dt=DT)
        planner.reset(ma.start_position, ma.start_orientation)
    else:
        lim = dataclasses.replace(LIMITS, joint_acceleration=JOINT_ACCELERATION)
        planner = cdmp.Planner(seq, limits=lim, dt=DT, robot=robot)
        planner.reset(ma.start_position, ma.start_orientation)
    n = int(round(seconds / DT))
    P, Qs = np.empty((n, 3)), np.empty((n, 4))
    J = np.empty((n, robot.n)) if robot is not None else None
    t0 = time.perf_counter()
    for k in range(n):
        ref = planner.step()
        P[k], Qs[k] = ref.position, ref.orientation
        if J is not None:
            J[k] = ref.joint_position
    planner.joints = J
    return P, Qs, planner, goals, time.perf_counter() - t0


def differences(P, Qs):
    """Per part, |velocity|, |acceleration|, |jerk| per step from the poses (at rest before)."""
    out = {}
    rel = Q.multiply(Qs[1:], Q.conjugate(Qs[:-1]))
    for part, v in (("linear", np.diff(P, axis=0) / DT), ("angular", Q.to_rotation_vector(rel) / DT)):
        v = np.vstack([np.zeros((2, 3)), v])
        a = np.diff(v, axis=0) / DT
        j = np.diff(a, axis=0) / DT
        out[part] = (np.linalg.norm(v[2:], axis=1), np.linalg.norm(a[1:], axis=1), np.linalg.norm(j, axis=1))
    return out


def measure(P, Qs, planner, goals):
    final, inter = goals[1], goals[0]
    e = np.linalg.norm(P - final[0], axis=1)
    out_ = (e > 1e-3) | (Q.angle_between(Qs, final[1]) > 1e-3)
    total = np.nan if out_[-1] else (np.flatnonzero(out_)[-1] + 1) * DT
    d = differences(P, Qs)
    over = 0
    for part, names in (("linear", ("linear_velocity", "linear_acceleration", "linear_jerk")),
                        ("angular", ("angular_velocity", "angular_acceleration", "angular_jerk"))):
        for order, (s, name) in enumerate(zip(d[part], names), start=1):
            slack = 4.0 * 2 ** order * EPS * max(1.0, np.abs(P).max()) / DT ** order * (1 if part == "linear" else 4)
            over += int(np.count_nonzero(s > getattr(LIMITS, name) * (1 + 1e-9) + slack))
    if not planner.switches:          # never came near the intermediate goal (e.g. an arm's joint limits)
        nan = float("nan")
        return {"total": total, "switch": nan, "speed": nan, "v_min": nan,
                "pass": float(np.linalg.norm(P - inter[0], axis=1).min()),
                "pass_angle": float(Q.angle_between(Qs, inter[1]).min()), "a_sw": nan, "alpha_sw": nan,
                "a_max": float(d["linear"][1].max()), "j_max": float(d["linear"][2].max()), "over": over}
    sw = planner.switches[0]
    ks = int(round(sw["t"] / DT))
    w = slice(max(ks - int(WINDOW / DT), 0), ks + int(WINDOW / DT))
    near = slice(max(ks - int(1.0 / DT), 0), ks + int(1.0 / DT))
    return {"total": total, "switch": sw["t"], "speed": sw["speed"], "v_min": float(d["linear"][0][near].min()),
            "pass": float(np.linalg.norm(P - inter[0], axis=1).min()),
            "pass_angle": float(Q.angle_between(Qs, inter[1]).min()),
            "a_sw": float(d["linear"][1][w].max()), "alpha_sw": float(d["angular"][1][w].max()),
            "a_max": float(d["linear"][1].max()), "j_max": float(d["linear"][2].max()), "over": over}


def joint_measure(planner, robot, P):
    """With a robot: steps over a joint velocity or acceleration bound (from the emitted joint
    positions, at rest before the first) and the largest distance of the emitted pose from FK of
    the emitted joints."""
    J = planner.joints
    v = np.diff(np.vstack([J[:1], J]), axis=0) / DT          # v[k]: from step k-1 to k
    a = np.diff(np.vstack([np.zeros((1, J.shape[1])), v]), axis=0) / DT
    over = int(np.count_nonzero((np.abs(v) > robot.velocity_limits * (1 + 1e-9) + 1e-9).any(axis=1)))
    over += int(np.count_nonzero((np.abs(a) > JOINT_ACCELERATION * (1 + 1e-9) + 1e-6).any(axis=1)))
    fk = max(float(np.linalg.norm(robot.forward_kinematics(J[k])[0] - P[k])) for k in range(0, len(J), 97))
    return over, fk


def comparison(pairs, robot=None):
    extra = " joint steps over a bound | \\|p − FK(q)\\| (m) |" if robot is not None else ""
    rows = ["| pair | mode | total time (s) | switch at (s) | speed at switch (m/s) | min speed ±1 s (m/s) | "
            "pass (mm) | pass (rad) | "
            "peak \\|a\\| at switch (m/s²) | peak \\|α\\| at switch (rad/s²) | peak \\|a\\| (m/s²) | "
            "peak \\|j\\| (m/s³) | steps over a bound | µs/step |" + extra,
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|" + ("---:|---:|" if extra else "")]
    for a, b in pairs:
        models = models_of(a, b)
        res = {}
        for mode, stop in (("stop-and-go", True), ("sequence", False)):
            P, Qs, pl, goals, wall = run(models, stop, robot=robot)
            m = res[mode] = measure(P, Qs, pl, goals)
            row = (f"| {a} → {b} | {mode} | {m['total']:.3f} | {m['switch']:.3f} | {m['speed']:.4f} | "
                   f"{m['v_min']:.4f} | "
                   f"{m['pass'] * 1e3:.1f} | {m['pass_angle']:.3f} | {m['a_sw']:.3f} | {m['alpha_sw']:.3f} | "
                   f"{m['a_max']:.3f} | {m['j_max']:.2f} | {m['over']} | {wall / len(P) * 1e6:.1f} |")
            if robot is not None:
                over, fk = joint_measure(pl, robot, P)
                row += f" {over} | {fk:.1e} |"
            rows.append(row)
        saved = res["stop-and-go"]["total"] - res["sequence"]["total"]
        print(f"  {a} -> {b}: {saved:.3f} s saved", file=sys.stderr, flush=True)
    return rows


def sweep(pairs, radii=(0.005, 0.01, 0.02, 0.05), angles=(0.1, 0.3)):
    rows = ["| pair | switch_radius (m) | switch_angle (rad) | time saved vs stop-and-go (s) | pass (mm) | "
            "speed at switch (m/s) | peak \\|a\\| at switch (m/s²) |", "|---|---:|---:|---:|---:|---:|---:|"]
    for a, b in pairs:
        models = models_of(a, b)
        t_stop = measure(*run(models, True)[:4])["total"]
        for ang in angles:
            for r in radii:
                m = measure(*run(models, False, r, ang)[:4])
                rows.append(f"| {a} → {b} | {r:g} | {ang:g} | {t_stop - m['total']:.3f} | {m['pass'] * 1e3:.1f} | "
                            f"{m['speed']:.4f} | {m['a_sw']:.3f} |")
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="one pair, the comparison only")
    ap.add_argument("--robot", action="store_true", help="the comparison with a Panda in the planner's loop")
    args = ap.parse_args(argv)
    pairs = PAIRS[:1] if args.quick else PAIRS
    if args.robot:
        robot = cdmp.Robot.load("panda")
        print(f"## Sequencing against stop-and-go with a Panda in the loop (dt = {DT * 1e3:g} ms, N = {N}, "
              f"joint acceleration <= {JOINT_ACCELERATION:g} rad/s²)\n")
        print("\n".join(comparison(pairs, robot)))
        return
    print(f"## Sequencing against stop-and-go (dt = {DT * 1e3:g} ms, N = {N}, switch_radius = "
          f"{SWITCH_RADIUS:g} m, switch_angle = {SWITCH_ANGLE:g} rad)\n")
    print("\n".join(comparison(pairs)))
    if not args.quick:
        print("\n## The switching rule: radius and angle\n")
        print("\n".join(sweep(pairs)))


if __name__ == "__main__":
    main()

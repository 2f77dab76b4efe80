"""A Franka Panda pours toward a cup on a conveyor: a real demonstration on a real arm model.

The RoboTasks9 ``pouring`` demonstration (kinesthetic teaching on a Panda; positions in its base
frame) is placed so that it starts at the Panda's home pose with the orientations as recorded,
fitted once (30 basis functions per degree of freedom), and replayed toward a goal that moves at
5 cm/s along x for 2 s (a conveyor) with the demonstrated final orientation. The reference is
executed on Pinocchio's Panda model (example-robot-data) through the joint-space filter: a QP per
1 ms step for the joint velocities, subject to the Panda's joint velocity and position limits and
to |v| <= 0.25 m/s, |omega| <= 1 rad/s on the end effector.

A second run halves joint 5's velocity limit below what the plan needs: the filter holds it, the
other joints take over what they can, and the arm still reaches the goal.

A third run puts the arm in the planner's loop (``cdmp.Planner(model, robot=...)``): the conveyor's
goal is streamed to ``planner.step`` every 1 ms as it moves, each step emits joint positions (the
joint QP inside the step), and the Cartesian bounds, with acceleration bounds too, are checked on the
forward kinematics of what was emitted.

Figures (PNG, into examples/output/ or $CDMP_EXAMPLES_OUT):
  panda_conveyor.png               the nominal run
  panda_conveyor_joint_limit.png   the run with one joint's velocity limit lowered

The demonstration is read from the shared data folder ``$CDMP_DATA`` (:func:`cdmp.io.data_dir`).

Run:  python examples/panda_conveyor.py
"""

import os
import pathlib

import numpy as np

import cdmp

HERE = pathlib.Path(__file__).resolve().parent
OUT = pathlib.Path(os.environ.get("CDMP_EXAMPLES_OUT", HERE / "output"))
OUT.mkdir(parents=True, exist_ok=True)
DATA = cdmp.io.data_dir() / "robotasks9" / "pouring.npy"

# --- fit and plan --------------------------------------------------------------------------
robot = cdmp.Robot.load("panda")                              # frame panda_hand_tcp, fingers locked
demo = cdmp.Demonstration.from_robotasks(DATA, index=0)       # 10 s, cm -> m
placed = cdmp.place_demonstration(demo, robot, anchor="start", orientation="keep")
model = cdmp.fit(placed, n_basis=30)

limits = cdmp.Limits(linear_velocity=0.25, angular_velocity=1.0)
reference = model.rollout(goal_velocity=[0.05, 0.0, 0.0], goal_motion_duration=2.0,
                          duration=20.0, dt=0.001)
print(f"reference: peak |v| {reference.speed.max():.3f} m/s, peak |w| "
      f"{reference.angular_speed.max():.3f} rad/s; the goal moves "
      f"{np.linalg.norm(reference.goal_position[-1] - reference.goal_position[0]) * 100:.1f} cm")

# --- execute on the arm --------------------------------------------------------------------
nominal = cdmp.execute(robot, reference, limits=limits)
for k, v in nominal.summary().items():
    print(f"  {k}: {np.round(v, 6) if isinstance(v, (float, list)) else v}")
print(f"  per-step filter time p50 {np.percentile(nominal.step_seconds, 50) * 1e6:.0f} us")
cdmp.plot_execution(nominal, reference.goal_position, OUT / "panda_conveyor.png",
                    title="Panda pours toward a conveyor goal (RoboTasks9 pouring, joint-space QP filter)")

j = int(np.argmax(nominal.peak_joint_velocity_ratio))
vl = robot.velocity_limits.copy()
vl[j] = 0.5 * nominal.peak_joint_velocity_ratio[j] * vl[j]
slow = robot.with_limits(velocity_limits=vl)
limited = cdmp.execute(slow, reference, limits=limits, q0=nominal.q[0])
print(f"joint {j + 1} limited to {vl[j]:.3f} rad/s (the plan needs "
      f"{nominal.peak_joint_velocity_ratio[j] * robot.velocity_limits[j]:.3f}): "
      f"active on {limited.limit_active.sum()} steps, peak ratio "
      f"{limited.peak_joint_velocity_ratio[j]:.6f}, max tracking error "
      f"{limited.max_tracking_error()[0] * 1e3:.2f} mm, final error "
      f"{limited.final_position_error * 1e3:.2f} mm / {limited.final_orientation_error:.4f} rad")
cdmp.plot_execution(limited, reference.goal_position, OUT / "panda_conveyor_joint_limit.png",
                    title=f"Panda, joint {j + 1} velocity limit lowered to {vl[j]:.2f} rad/s")

# --- the arm in the planner's loop: the goal streamed as the conveyor moves -----------------
loop_limits = cdmp.Limits(linear_velocity=0.15, angular_velocity=0.4, linear_acceleration=0.5,
                          angular_acceleration=2.0)                     # tighter: the filter acts
planner = cdmp.Planner(model, limits=loop_limits, dt=0.001, robot=robot)
planner.reset(model.start_position, model.start_orientation, joint_position=nominal.q[0])
goal, belt = model.goal_position.copy(), np.array([0.05, 0.0, 0.0])
qs, active = [nominal.q[0]], 0
for k in range(20000):
    moving = k < 2000                                   # the conveyor runs for 2 s, then stops
    ref = planner.step(goal, model.goal_orientation, goal_velocity=belt if moving else None)
    qs.append(ref.joint_position)
    active += bool(ref.filter_active)
    if moving:
        goal = goal + 0.001 * belt
qs = np.array(qs)
P, Qo = robot.forward_kinematics_path(qs)               # what the arm is sent, as poses
v = np.diff(P, axis=0) / 0.001
w = cdmp.quaternion.to_rotation_vector(cdmp.quaternion.multiply(Qo[1:], cdmp.quaternion.conjugate(Qo[:-1]))) / 0.001
a = np.diff(v, axis=0) / 0.001
qd = np.diff(qs, axis=0) / 0.001
loop_final = (np.linalg.norm(P[-1] - goal), float(cdmp.quaternion.angle_between(Qo[-1], model.goal_orientation)))
print(f"in the loop (0.15 m/s, 0.4 rad/s, 0.5 m/s², 2 rad/s²): the filter acted on {active} of 20000 steps")
print(f"  peak |v| {np.linalg.norm(v, axis=1).max():.4f} m/s, |w| {np.linalg.norm(w, axis=1).max():.4f} "
      f"rad/s, |a| {np.linalg.norm(a, axis=1).max():.4f} m/s² (from FK of the joint positions); peak joint "
      f"speed / limit {np.max(np.abs(qd) / robot.velocity_limits):.3f}; final error {loop_final[0] * 1e3:.4f} mm / "
      f"{loop_final[1]:.2e} rad")

# --- self-check ----------------------------------------------------------------------------
for rep in (nominal, limited):
    assert rep.joint_velocity_violations == 0 and rep.joint_position_violations == 0
    assert rep.cartesian_violations == 0
    assert rep.final_position_error < 1e-3 and rep.final_orientation_error < 1e-2
assert not nominal.limit_active.any() and nominal.max_tracking_error()[0] < 1e-3
assert limited.limit_active.any() and limited.peak_joint_velocity_ratio[j] <= 1 + 1e-9
assert np.linalg.norm(v, axis=1).max() <= 0.15 * (1 + 1e-6) and np.linalg.norm(a, axis=1).max() <= 0.5 * (1 + 1e-6)
assert np.linalg.norm(w, axis=1).max() <= 0.4 * (1 + 1e-6) and np.all(np.abs(qd) <= robot.velocity_limits * (1 + 1e-9))
assert active > 0
assert robot.within_limits(qs.min(axis=0)) and robot.within_limits(qs.max(axis=0))
assert loop_final[0] < 1e-3 and loop_final[1] < 1e-2
print(f"ok: figures in {OUT}")

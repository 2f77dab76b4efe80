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

# --- self-check ----------------------------------------------------------------------------
for rep in (nominal, limited):
    assert rep.joint_velocity_violations == 0 and rep.joint_position_violations == 0
    assert rep.cartesian_violations == 0
    assert rep.final_position_error < 1e-3 and rep.final_orientation_error < 1e-2
assert not nominal.limit_active.any() and nominal.max_tracking_error()[0] < 1e-3
assert limited.limit_active.any() and limited.peak_joint_velocity_ratio[j] <= 1 + 1e-9
print(f"ok: figures in {OUT}")

"""Fig. 7 of the paper with an obstacle on the way: a composite DMP avoids a sphere, reaches a moving goal.

The composite (position + orientation) DMP of paper_fig7.py (the paper's preset) is replayed by the
online planner (cdmp.Planner, 1 kHz, exact safety filter) toward a goal that moves at 0.04 m/s and
turns at 0.1 rad/s for 2 s, then stops (problems/paper_fig7_obstacle.toml). A sphere of 3 cm radius
sits on the path the planner takes without it. With the sphere in the filter (a discrete-time
barrier on the executed velocity, docs/obstacles.md), every emitted pose stays outside it, the
speed, acceleration and jerk limits hold (near the sphere the filter keeps a jerk-limited braking
distance), and position and orientation still reach the moving goal.
The clearance is measured here with the report's own geometry (cdmp.app.obstacle_tables), not
with the planner's barrier rows.

Figures (PNG, into examples/output/ or $CDMP_EXAMPLES_OUT):
  paper_fig7_obstacle_path.png        3-D path with and without the sphere, the goal's path (equal aspect)
  paper_fig7_obstacle_clearance.png   clearance to the sphere with and without it; speeds against the limits

Run:  python examples/paper_fig7_obstacle.py
"""

import dataclasses
import os
import pathlib

import numpy as np

import cdmp
from cdmp.app import plot
from cdmp.app.obstacle_tables import OBSTACLE_TOLERANCE, signed_distances
from cdmp.app.plan_stage import planner_planner
from cdmp.app.plot_obstacles import plot_clearance
from cdmp.app.problem import load_problem

HERE = pathlib.Path(__file__).resolve().parent
OUT = pathlib.Path(os.environ.get("CDMP_EXAMPLES_OUT", HERE / "output"))
OUT.mkdir(parents=True, exist_ok=True)

# --- fit, then plan with and without the sphere --------------------------------------------
problem = load_problem(HERE.parent / "problems" / "paper_fig7_obstacle.toml")
demo = problem.load_demonstration()
limits = problem.make_limits()
shapes = problem.make_obstacles()
model = cdmp.fit(demo, preset="paper", **problem.dmp_params())   # the paper's DMP (Table 1)
free = planner_planner(model, dataclasses.replace(problem, obstacles=[]), limits)   # same filter, no sphere
traj = planner_planner(model, problem, limits)                   # what `cdmp solve` plans
t_stop = problem.task["goal_motion_duration"]

# --- figures -------------------------------------------------------------------------------
fig, (ax,) = plot.new_figure(1, figsize=(6.8, 6.0), projection="3d")
ax.plot(*free.position[::5].T, color="tab:gray", ls="--", lw=1.4, label="plan without the sphere")
plot.plot_path(traj, demo, ax=ax, label="plan with the sphere", obstacles=shapes,
               title="Fig. 7 with an obstacle: composite DMP toward a moving goal")
ax.view_init(elev=22, azim=-70)
plot.save_figure(fig, OUT / "paper_fig7_obstacle_path.png")

fig, axs = plot.new_figure(3, figsize=(7.0, 7.4))
plot_clearance(free, shapes, ax=axs[0], label="without", style="--")
plot_clearance(traj, shapes, getattr(traj, "blocked", None), ax=axs[0], label="with",
               title="Fig. 7 with an obstacle: clearance to the sphere")
plot.plot_speeds(traj, limits, axes=axs[1:], title="speeds with the sphere, against the limits")
axs[0].set_xlabel("")
for a in axs:
    a.axvline(t_stop, color="grey", lw=0.8, ls=":")
plot.save_figure(fig, OUT / "paper_fig7_obstacle_clearance.png")

# --- self-check ----------------------------------------------------------------------------
d_free = signed_distances(shapes, free.position, free.t).min(axis=1)
d = signed_distances(shapes, traj.position, traj.t).min(axis=1)
collisions = int(np.count_nonzero(d < -OBSTACLE_TOLERANCE))
ep, eo = traj.final_position_error(), traj.final_orientation_error()
print(f"without the sphere: min clearance {d_free.min() * 1e3:.2f} mm "
      f"({np.count_nonzero(d_free < 0)} poses inside it)")
print(f"with the sphere:    min clearance {d.min() * 1e3:.3f} mm, collisions {collisions}, "
      f"blocked steps {int(np.count_nonzero(traj.blocked))}")
print(f"final error {ep * 1e3:.2e} mm / {eo:.2e} rad; peak |v| {traj.speed.max():.4f} m/s "
      f"(limit {limits.linear_velocity}), peak |omega| {traj.angular_speed.max():.3f} rad/s "
      f"(limit {limits.angular_velocity})")
assert d_free.min() < -0.01, "the sphere must be on the path planned without it"
assert collisions == 0 and d.min() >= -OBSTACLE_TOLERANCE, "no emitted pose may enter the sphere"
assert not traj.blocked.any() and traj.feasible.all()
assert ep <= 1e-3 and eo <= 1e-3, "position and orientation must reach the moving goal"
assert np.linalg.norm(traj.goal_position[-1] - traj.goal_position[0]) > 0.05, "the goal must move"
assert traj.speed.max() <= limits.linear_velocity * (1 + 1e-9)
assert traj.angular_speed.max() <= limits.angular_velocity * (1 + 1e-9)
dt = traj.t[1] - traj.t[0]
acc = np.linalg.norm(np.diff(traj.velocity, axis=0), axis=1) / dt
jerk = np.linalg.norm(np.diff(traj.velocity, 2, axis=0), axis=1) / dt ** 2
assert acc.max() <= limits.linear_acceleration * (1 + 1e-9)
assert jerk.max() <= limits.linear_jerk * (1 + 1e-9)
print(f"ok: figures in {OUT}")

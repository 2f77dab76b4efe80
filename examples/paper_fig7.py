"""Fig. 7 of the paper: a composite DMP reaching a goal that translates and rotates.

A composite (position + orientation) DMP is fitted to the built-in "paper_fig7" demonstration and
replayed toward a goal that moves at 0.04 m/s and turns at 0.1 rad/s for 2 s, then stops
(problems/paper_fig7_composite_moving_goal.toml; the default problem of ``cdmp solve``). Position
and orientation share one phase and one tau, and reach the moving goal together: the final errors
are below 1 mm and 1e-3 rad, and the speed limits of the problem hold along the plan.

Figures (PNG, into examples/output/ or $CDMP_EXAMPLES_OUT):
  paper_fig7_path.png                3-D path with the goal's path
  paper_fig7_position.png            per-axis position with the goal's
  paper_fig7_orientation_error.png   orientation error to the goal (log scale)
  paper_fig7_tau.png                 tau and the phase x

Run:  python examples/paper_fig7.py
"""

import os
import pathlib

import numpy as np

import cdmp
from cdmp.app import plot
from cdmp.app.problem import load_problem

HERE = pathlib.Path(__file__).resolve().parent
OUT = pathlib.Path(os.environ.get("CDMP_EXAMPLES_OUT", HERE / "output"))
OUT.mkdir(parents=True, exist_ok=True)

# --- fit and replay ------------------------------------------------------------------------
problem = load_problem(HERE.parent / "problems" / "paper_fig7_composite_moving_goal.toml")
demo = problem.load_demonstration()
limits = problem.make_limits()
model = cdmp.fit(demo, preset="paper", **problem.dmp_params())   # the paper exactly (Table 1)
traj = model.rollout(**problem.rollout_kwargs(model))
t_stop = problem.task["goal_motion_duration"]

# --- figures -------------------------------------------------------------------------------
plot.save_figure(plot.plot_path(traj, demo, title="Fig. 7: composite DMP toward a moving goal"),
                 OUT / "paper_fig7_path.png")
fig = plot.plot_positions(traj, demo, title="Fig. 7: per-axis position and the moving goal")
for a in fig.axes:
    a.axvline(t_stop, color="grey", lw=0.8, ls=":")
plot.save_figure(fig, OUT / "paper_fig7_position.png")
fig = plot.plot_orientation_error(traj, title="Fig. 7: orientation error to the (rotating) goal")
fig.axes[0].axvline(t_stop, color="grey", lw=0.8, ls=":", label="goal stops")
fig.axes[0].legend(loc="best", fontsize="small")
plot.save_figure(fig, OUT / "paper_fig7_orientation_error.png")
plot.save_figure(plot.plot_tau(traj, rate=False, title="Fig. 7: temporal scaling τ and phase x"),
                 OUT / "paper_fig7_tau.png")

# --- self-check ----------------------------------------------------------------------------
ep, eo = traj.final_position_error(), traj.final_orientation_error()
settled = traj.t > t_stop + 0.5
print(f"final error {ep * 1e3:.4f} mm / {eo:.2e} rad; tau {traj.tau[0]:.3f} -> {traj.tau[-1]:.3f} s")
print(f"peak |v| {traj.speed.max():.3f} m/s (limit {limits.linear_velocity}), "
      f"peak |omega| {traj.angular_speed.max():.3f} rad/s (limit {limits.angular_velocity})")
assert np.linalg.norm(traj.goal_position[-1] - traj.goal_position[0]) > 0.05, "the goal must move"
assert ep <= 1e-3 and eo <= 1e-3, "position and orientation must reach the moving goal"
assert np.ptp(traj.tau[settled]) < 1e-9, "tau must settle once the goal stops"
assert traj.speed.max() <= limits.linear_velocity
assert traj.angular_speed.max() <= limits.angular_velocity
print(f"ok: figures in {OUT}")

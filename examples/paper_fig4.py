"""Fig. 4 of the paper: a position DMP toward a goal that moves away, then stops.

A position-only DMP is fitted to a demonstrated A -> B motion (the built-in synthetic
demonstration "paper_fig4", minimum-jerk timing, bowed path). It is replayed toward a goal that
starts at B and moves at a known constant velocity (0.05 m/s along y, for 2 s) to C, then stops
(problems/paper_fig4_moving_goal.toml). The temporal scaling tau adapts (paper eqs. 20-22): it
rises while the goal moves away from the start and settles once the goal stops, and the DMP
reaches C.

Figures (PNG, into examples/output/ or $CDMP_EXAMPLES_OUT):
  paper_fig4_path.png      3-D path with the moving target
  paper_fig4_axes.png      per-axis position and velocity, with the goal's
  paper_fig4_tau.png       tau and its rate

Run:  python examples/paper_fig4.py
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
problem = load_problem(HERE.parent / "problems" / "paper_fig4_moving_goal.toml")
demo = problem.load_demonstration()
model = cdmp.fit(demo, preset="paper", **problem.dmp_params())   # the paper exactly (Table 1)
traj = model.rollout(**problem.rollout_kwargs(model))
t_stop = problem.task["goal_motion_duration"]
A, B, C = demo.position[0], traj.goal_position[0], traj.goal_position[-1]
tau_dot = np.gradient(traj.tau, traj.t)

# --- figures -------------------------------------------------------------------------------
fig = plot.plot_path(traj, demo, title="Fig. 4: position DMP toward a goal moving B → C")
ax = fig.axes[0]
for name, p in (("A", A), ("B", B), ("C", C)):
    ax.text(*p, f"  {name}", fontsize=12, weight="bold")
plot.save_figure(fig, OUT / "paper_fig4_path.png")

fig, axs = plot.new_figure(3, 2, figsize=(11.0, 7.5))
plot.plot_positions(traj, demo, axes=axs[0::2], title="position and goal")
plot.plot_velocities(traj, axes=axs[1::2], title="velocity and goal velocity")
for a in axs:
    a.axvline(t_stop, color="grey", lw=0.8, ls=":")
fig.suptitle("Fig. 4: per-axis position and velocity (goal stops at the dotted line)")
plot.save_figure(fig, OUT / "paper_fig4_axes.png")

fig = plot.plot_tau(traj, phase=False, title="Fig. 4: temporal scaling τ (goal stops at the dotted line)")
for a in fig.axes:
    a.axvline(t_stop, color="grey", lw=0.8, ls=":", label="goal stops")
fig.axes[0].legend(loc="best", fontsize="small")
plot.save_figure(fig, OUT / "paper_fig4_tau.png")

# --- self-check ----------------------------------------------------------------------------
moving = (traj.t > 0.01) & (traj.t < t_stop - 0.01)
settled = traj.t > t_stop + 0.5
dist = np.linalg.norm(traj.goal_position - A, axis=1)
tau_expected = model.tau_d * np.linalg.norm(C - A) / np.linalg.norm(B - A)     # eq. 21, kappa = 1
print(f"goal distance from the start: {dist[0]:.3f} m -> {dist[-1]:.3f} m")
print(f"tau: {traj.tau[0]:.3f} s -> {traj.tau[-1]:.4f} s (eq. 21 predicts {tau_expected:.4f} s); "
      f"min tau' while the goal moves {tau_dot[moving].min():.4f}, max |tau'| after "
      f"{np.abs(tau_dot[settled]).max():.2e}")
print(f"final position error {traj.final_position_error() * 1e3:.4f} mm, "
      f"peak speed {traj.speed.max():.3f} m/s")
assert np.all(np.diff(dist[traj.t < t_stop]) > 0), "the goal must move away from the start"
assert tau_dot[moving].min() > 0, "tau must rise while the goal moves away"
assert np.abs(tau_dot[settled]).max() < 1e-6, "tau must settle once the goal stops"
assert abs(traj.tau[-1] - tau_expected) < 1e-6 * tau_expected
assert traj.final_position_error() < 1e-3
print(f"ok: figures in {OUT}")

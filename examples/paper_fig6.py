"""Fig. 6 of the paper: an orientation DMP replayed with twice the execution time.

A composite DMP is fitted to the built-in "paper_fig6" demonstration (90 deg about z with a 25 deg
bump about x, 3 s, minimum-jerk timing) and replayed at the demonstrated speed (time_scale 1) and
twice as slow (time_scale 2, problems/paper_fig6_orientation_time_scaling.toml). The orientation
follows the same path in half the speed: q_2(2 t) = q_1(t), and the angular velocity halves,
omega_2(2 t) = omega_1(t) / 2.

Figures (PNG, into examples/output/ or $CDMP_EXAMPLES_OUT):
  paper_fig6_orientation.png        quaternion components: demonstration, x1 and x2 execution
  paper_fig6_angular_velocity.png   angular velocity per axis and its norm, x1 and x2

Run:  python examples/paper_fig6.py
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

# --- fit and replay at x1 and x2 -------------------------------------------------------------
problem = load_problem(HERE.parent / "problems" / "paper_fig6_orientation_time_scaling.toml")
demo = problem.load_demonstration()
model = cdmp.fit(demo, preset="paper", **problem.dmp_params())   # the paper exactly (Table 1)
task = problem.rollout_kwargs(model)
kappa = task["time_scale"]
slow = model.rollout(**task)
normal = model.rollout(**{**task, "time_scale": 1.0, "duration": task["duration"] / kappa})

# --- figures -------------------------------------------------------------------------------
fig, axs = plot.new_figure(4, figsize=(8.0, 8.5))
plot.plot_orientation(normal, demo, axes=axs, label="×1", goal=False)
plot.plot_orientation(slow, axes=axs, label=f"×{kappa:g}", goal=False, style="--",
                      title=f"Fig. 6: orientation, demonstration vs ×1 and ×{kappa:g} execution time")
plot.save_figure(fig, OUT / "paper_fig6_orientation.png")

fig, axs = plot.new_figure(4, figsize=(8.0, 8.5))
plot.plot_angular_velocity(normal, axes=axs[:3], label="×1")
plot.plot_angular_velocity(slow, axes=axs[:3], label=f"×{kappa:g}", style="--",
                           title=f"Fig. 6: angular velocity, ×1 and ×{kappa:g} execution time")
td = demo.t - demo.t[0]
axs[3].plot(td, np.linalg.norm(demo.angular_velocity, axis=1), ":", color="k", label="demonstration")
axs[3].plot(normal.t, normal.angular_speed, color="tab:purple", label="|ω| ×1")
axs[3].plot(slow.t, slow.angular_speed, "--", color="tab:orange", label=f"|ω| ×{kappa:g}")
axs[3].set_ylabel("|ω| [rad/s]")
axs[3].set_xlabel("time [s]")
axs[3].grid(alpha=0.3)
axs[3].legend(loc="best", fontsize="small")
plot.save_figure(fig, OUT / "paper_fig6_angular_velocity.png")

# --- self-check ----------------------------------------------------------------------------
ratio = slow.angular_speed.max() / normal.angular_speed.max()
step = int(round(kappa))                       # slow.t[k * 2] = 2 normal.t[k] on the same dt grid
same_path = cdmp.quaternion.angle_between(slow.orientation[::step][: len(normal.t)],
                                          normal.orientation[: len(slow.t[::step])]).max()
print(f"peak |omega|: x1 {normal.angular_speed.max():.4f} rad/s, x{kappa:g} "
      f"{slow.angular_speed.max():.4f} rad/s, ratio {ratio:.4f} (expected {1 / kappa:.4f})")
print(f"largest angle between q_x{kappa:g}({kappa:g} t) and q_x1(t): {same_path:.2e} rad; "
      f"final orientation error {slow.final_orientation_error():.2e} rad")
assert abs(ratio - 1 / kappa) <= 0.02 / kappa, "the angular-velocity peak must scale by 1/kappa (+-2 %)"
assert same_path < 1e-3, "the orientation path must not change with the time scale"
assert slow.final_orientation_error() <= 1e-3
print(f"ok: figures in {OUT}")

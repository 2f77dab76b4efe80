"""What the figures of ``cdmp solve`` carry (issue #20), checked on the figure objects themselves:
axes, units, the series drawn, equal aspect, planar data in 2-D, the goal-stop marker."""

import pathlib

import numpy as np
import pytest

from cdmp.app import report
from cdmp.app.plot_report import goal_stop_time, is_planar, report_figures
from cdmp.app.problem import builtin_problem, load_problem
from cdmp.model.trajectory import Trajectory

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _solved(problem):
    demo = problem.load_demonstration()
    model, _ = report.fit_stage(problem, demo)
    traj, _ = report.plan_stage(model, problem, problem.make_limits())
    return traj, demo


@pytest.fixture(scope="module")
def fig7():
    p = builtin_problem("paper_fig7", ["task.dt=0.005", "task.time_scale=2.0"])
    traj, demo = _solved(p)
    return p, traj, demo, report_figures(traj, demo, p.make_limits(), "t", time_scale=2.0)


def labels(ax):
    return [ln.get_label() for ln in ax.get_lines()]


def test_velocity_figure_has_linear_and_angular_axes_with_goal_and_scaled_demo(fig7):
    p, traj, demo, figs = fig7
    axs = figs["velocity.png"].axes
    ylab = [a.get_ylabel() for a in axs]
    assert ylab == ["|v| [m/s]", "|ω| [rad/s]", "vx [m/s]", "vy [m/s]", "vz [m/s]",
                    "ωx [rad/s]", "ωy [rad/s]", "ωz [rad/s]"]
    for a in axs[2:]:
        lab = labels(a)
        assert any("(plan)" in s for s in lab) and any(s.startswith("goal ") for s in lab)
        assert "demonstration (time ×2)" in lab
    # the demonstration drawn is the recording stretched by κ = 2: its time axis and speeds
    demo_line = next(ln for ln in axs[0].get_lines() if ln.get_label().startswith("demonstration"))
    t, y = demo_line.get_data()
    np.testing.assert_allclose(t[-1], 2.0 * (demo.t[-1] - demo.t[0]))
    np.testing.assert_allclose(y.max(), np.linalg.norm(demo.velocity, axis=1).max() / 2.0)
    # the limits are drawn
    assert any("limit 0.25 m/s" in s for s in labels(axs[0]))
    # the goal moves for 2 s then stops: a vertical marker at its stop on every panel
    ts = goal_stop_time(traj)
    assert ts == pytest.approx(2.0, abs=0.01)
    for a in axs:
        assert any(np.allclose(ln.get_xdata(), ts) for ln in a.get_lines())


def test_goal_angular_velocity_is_drawn_from_the_goal_orientations(fig7):
    p, traj, demo, figs = fig7
    wz = figs["velocity.png"].axes[7]
    goal = next(ln for ln in wz.get_lines() if ln.get_label() == "goal ωz")
    y = goal.get_ydata()
    assert y.max() == pytest.approx(p.task["goal_angular_velocity"][2], rel=1e-6)
    assert abs(y[-1]) < 1e-9


def test_path_is_3d_at_equal_aspect_with_frames_and_abc(fig7):
    _, traj, _, figs = fig7
    ax = figs["path.png"].axes[0]
    spans = [np.ptp(ax.get_xlim()), np.ptp(ax.get_ylim()), np.ptp(ax.get_zlim())]
    np.testing.assert_allclose(spans, spans[0], rtol=1e-9)
    assert np.allclose(ax.get_box_aspect(), ax.get_box_aspect()[0])
    texts = {t.get_text().strip() for t in ax.texts}
    assert {"A", "B", "C"} <= texts
    quivers = [c for c in ax.collections if type(c).__name__ == "Line3DCollection"]
    assert len(quivers) >= 3 * 3                    # at least three frames of three axes
    assert [ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()] == ["x [m]", "y [m]", "z [m]"]


def test_orientation_figure_has_a_log_error_axis(fig7):
    _, _, _, figs = fig7
    axs = figs["orientation.png"].axes
    assert axs[-1].get_yscale() == "log" and axs[-1].get_ylabel() == "angle to goal [rad]"
    assert [a.get_ylabel() for a in axs[:4]] == ["qw [-]", "qx [-]", "qy [-]", "qz [-]"]


def test_planar_data_is_drawn_in_2d_without_z_panels():
    """LASA handwriting (z = 0 throughout): a 2-D path at equal aspect, no z panels."""
    p = load_problem(ROOT / "problems" / "lasa_angle.toml", ["task.dt=0.005"])
    traj, demo = _solved(p)
    assert is_planar(traj, demo)
    figs = report_figures(traj, demo, p.make_limits(), "planar")
    ax = figs["path.png"].axes[0]
    assert ax.name != "3d" and ax.get_aspect() == 1.0
    assert {t.get_text() for t in ax.texts} >= {"A", "B"}
    assert [a.get_ylabel() for a in figs["position.png"].axes] == ["x [m]", "y [m]"]
    assert [a.get_ylabel() for a in figs["velocity.png"].axes] == ["|v| [m/s]", "vx [m/s]", "vy [m/s]"]
    # a 3-D demonstration is not planar
    q = builtin_problem("paper_fig4", ["task.dt=0.01"])
    assert not is_planar(*_solved(q))


def test_a_constant_tau_is_drawn_as_zero_rate_not_noise():
    p = builtin_problem("paper_fig6", ["task.dt=0.005"])
    traj, demo = _solved(p)
    rate_ax = report_figures(traj, demo, p.make_limits(), "")["tau.png"].axes[1]
    if np.ptp(np.gradient(traj.tau, traj.t)) < 1e-9:
        assert labels(rate_ax) == ["dτ/dt = 0 (to rounding)"] and rate_ax.get_ylim() == (-0.1, 0.1)
    else:
        assert labels(rate_ax) == ["dτ/dt"]


def test_robot_figure_keeps_m_per_s_and_rad_per_s_on_separate_axes():
    from cdmp.app.plot import _cartesian_speed_panel, new_figure
    from cdmp.online.execution import ExecutionReport  # noqa: F401 - the type the panel reads

    class R:
        t = np.linspace(0, 1, 11)
        linear_speed = np.linspace(0, 0.2, 11)
        angular_speed = np.linspace(0, 0.8, 11)
        linear_velocity_limit, angular_velocity_limit = 0.25, 1.0
        limit_active = np.zeros(11, bool)

    fig, (ax,) = new_figure(1)
    _cartesian_speed_panel(ax, R())
    twin = [a for a in fig.axes if a is not ax]
    assert ax.get_ylabel() == "|v| [m/s]" and twin and twin[0].get_ylabel() == "|ω| [rad/s]"


def test_report_writes_every_figure_as_a_png(tmp_path):
    p = builtin_problem("paper_fig7", ["task.dt=0.01"])
    rep = report.solve(p, tmp_path)
    assert set(rep["figures"]) == {"path.png", "position.png", "velocity.png", "orientation.png", "tau.png"}
    for n in rep["figures"]:
        assert (tmp_path / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert isinstance(Trajectory, type)


def test_position_and_orientation_draw_the_demonstration_time_scaled(fig7):
    _, _, demo, figs = fig7
    for name in ("position.png", "orientation.png"):
        ax = figs[name].axes[0]
        line = next(ln for ln in ax.get_lines() if ln.get_label() == "demonstration")
        assert line.get_xdata()[-1] == pytest.approx(2.0 * (demo.t[-1] - demo.t[0]))
        assert "demonstration time ×2" in ax.get_title()

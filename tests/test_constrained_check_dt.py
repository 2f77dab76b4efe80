"""The envelope check's coarse grid (``check_dt``, issue #14): ranking the check's points on
rollouts twice as coarse as the constraint grid (the default) gives the same verdict and the
same weights as ranking them at the constraint grid itself (the slow path), on seeded cases of
the real pouring demonstration; the rechecks at ``verify_dt`` decide in both."""

import numpy as np
import pytest

import cdmp
from cdmp.fitting.constrained.problem import MAX_GRID_DT, check_options

from conftest import robotasks_path

DATA = robotasks_path("pouring")
N = 10
KAPPA = 0.5
SAME = 1e-12          # relative: the same weights (the same tasks added, the same solves)


@pytest.fixture(scope="module")
def demo():
    return cdmp.Demonstration.from_robotasks(DATA, index=0)


@pytest.fixture(scope="module")
def lstsq(demo):
    return cdmp.fit(demo, n_basis=N)


@pytest.fixture(scope="module")
def peaks(lstsq):
    tr = lstsq.rollout(time_scale=KAPPA)
    return {"v": float(tr.speed.max()), "w": float(tr.angular_speed.max())}


def _cases(lstsq, peaks):
    g = lstsq.goal_position
    return {
        "goal_speed": (cdmp.Envelope(goal_speed=0.05, time_scale=KAPPA),
                       cdmp.Limits(linear_velocity=0.93 * peaks["v"])),
        "box_speed": (cdmp.Envelope(goal_box=(g - 0.02, g + 0.02), time_scale=KAPPA, goal_speed=0.05),
                      cdmp.Limits(linear_velocity=0.93 * peaks["v"], angular_velocity=0.9 * peaks["w"])),
    }


@pytest.mark.parametrize("case", ["goal_speed", "box_speed"])
def test_coarse_check_gives_the_verdict_and_weights_of_the_check_at_the_grid(demo, lstsq, peaks, case):
    env, lim = _cases(lstsq, peaks)[case]
    fits = {}
    for name, opts in (("default", {}), ("at dt", {"check_dt": 0.01})):
        fits[name] = cdmp.fit(demo, n_basis=N, method="nlp", time_scale=KAPPA, limits=lim, envelope=env,
                              nlp_options=opts)
    a, b = fits["default"], fits["at dt"]
    ea, eb = a.fit_info["envelope_check"], b.fit_info["envelope_check"]
    # the same verdict, reached the same way: rounds, tasks added, worst dense ratio per round
    assert len(ea["rounds"]) == len(eb["rounds"]) and ea["added_scenarios"] == eb["added_scenarios"]
    assert [r["worst_ratio"] for r in ea["rounds"]] == pytest.approx([r["worst_ratio"] for r in eb["rounds"]],
                                                                      rel=SAME)
    assert a.fit_info["scenario_names"] == b.fit_info["scenario_names"]
    for wa, wb in ((a.weights_position, b.weights_position), (a.weights_orientation, b.weights_orientation)):
        assert np.abs(wa - wb).max() <= SAME * np.abs(wb).max()
    for k in lim.items():
        assert a.fit_info["peak_envelope"][k[0]] <= k[1] * (1 + 1e-9)


def test_check_dt_is_validated(demo, lstsq, peaks):
    env, lim = _cases(lstsq, peaks)["goal_speed"]

    def opts(**kw):
        return check_options(lstsq, demo, lim, KAPPA, env, {}, dt=kw.pop("dt", 0.01), horizon=1.5,
                             trajectory_weight=0.0, ridge=None, norm="euclidean", solver="auto", verify_dt=None,
                             tol=1e-9, max_refinements=4, max_iter=500, ipopt_options=None, margins=None,
                             **kw)[2]

    assert opts().check_dt == 0.02
    assert opts(dt=0.04).check_dt == 0.04          # 2 dt would be coarser than MAX_GRID_DT
    assert opts(check_dt=0.03).check_dt == pytest.approx(0.03)
    for bad in (0.015, 0.005, 2 * MAX_GRID_DT, -0.01):
        with pytest.raises(cdmp.InvalidParameterError, match="check_dt"):
            opts(check_dt=bad)

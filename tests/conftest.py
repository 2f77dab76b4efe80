"""Shared fixtures: the real demonstrations in ``$CDMP_DATA`` (:func:`cdmp.io.data_dir`)."""

import os
from pathlib import Path

import numpy as np
import pytest

import cdmp.io
from cdmp import quaternion as Q

ROOT = Path(__file__).resolve().parents[1]
DATA = cdmp.io.data_dir()


def robotasks_path(task: str) -> Path:
    p = DATA / "robotasks9" / f"{task}.npy"
    if not p.exists():
        raise FileNotFoundError(f"real demonstration {p} missing: set CDMP_DATA to the shared data folder")
    return p


@pytest.fixture(scope="session")
def data_dir():
    return DATA


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


# ---------------------------------------------------------------- certification (bottle2shelf demo 0)
@pytest.fixture(scope="session")
def bottle():
    import cdmp
    return cdmp.Demonstration.from_robotasks(robotasks_path("bottle2shelf"), index=0)


@pytest.fixture(scope="session")
def bottle_position_model(bottle):
    import cdmp
    return cdmp.fit(cdmp.Demonstration(bottle.t, bottle.position), n_basis=30, tau_adaptation=False)


@pytest.fixture(scope="session")
def bottle_composite_model(bottle):
    import cdmp
    return cdmp.fit(bottle, n_basis=20, tau_adaptation=False)


def certify_envelope(model, dp=0.01, dg=0.05, kappa=(1.0, 1.5), **kw):
    """Start box +-dp, goal box +-dg (m) around the model's demonstration, time scales ``kappa``."""
    import cdmp
    p0, g = model.start_position, model.goal_position
    return cdmp.Envelope(start_box=(p0 - dp, p0 + dp), goal_box=(g - dg, g + dg), time_scale=kappa, **kw)


# ---------------------------------------------------------------- problem files
def assert_solve_refuses(cases: dict, tmp_path, capsys, *flags: str) -> None:
    """``cases``: name -> (problem-file text, what the error must name). ``cdmp solve`` of each
    exits 1 with a one-line error that names it."""
    from cdmp.app import cli
    for name, (body, what) in cases.items():
        path = tmp_path / f"{name}.toml"
        path.write_text(body)
        code = cli.main(["solve", str(path), "--out", str(tmp_path / name), "--no-plots", *flags])
        _, err = capsys.readouterr()
        assert code == 1 and what in err and "\n" not in err.strip(), (name, err)


# ---------------------------------------------------------------- planner tests
def position_only_pair(tasks=("matfolding", "bottle2shelf"), n_basis=20):
    """Position-only models of demo 0 of two RoboTasks9 tasks and a cdmp.Sequence of them that
    passes the second one's start on the way to its goal: ``(models, sequence)``."""
    import cdmp
    ms = []
    for t in tasks:
        d = cdmp.Demonstration.from_robotasks(robotasks_path(t), index=0)
        ms.append(cdmp.fit(cdmp.Demonstration(d.t, d.position), n_basis=n_basis))
    return ms, cdmp.Sequence(ms, [(ms[1].start_position, None), (ms[1].goal_position, None)])


def random_direction(rng):
    d = rng.normal(size=3)
    return d / np.linalg.norm(d)


def goal_args(model, U, k):
    """``(position, orientation, velocity, angular_velocity)`` of column ``k`` of a goal sequence
    (the arguments of :meth:`Planner.step`), read through the model's goal layout."""
    G = model.structure.goal.split(U[:, k])
    return G["position"], G.get("orientation"), G["velocity"], G.get("angular_velocity")


# ---------------------------------------------------------------- the emitted poses
def pose_differences(P, Qs, dt, v0=None, w0=None):
    """Velocities, accelerations and jerks read from the emitted poses alone (the state before
    the first step at rest, or moving at ``v0``, ``w0``): lists of (T-1, 3), (T-1, 3), (T-1, 3)
    per part (``"linear"``, ``"angular"``)."""
    v = np.diff(P, axis=0) / dt
    out = {"linear": [v]}
    if Qs is not None:
        rel = Q.multiply(Qs[1:], Q.conjugate(Qs[:-1]))
        out["angular"] = [Q.to_rotation_vector(rel) / dt]
    start = {"linear": np.zeros(3) if v0 is None else v0, "angular": np.zeros(3) if w0 is None else w0}
    for part, series in out.items():
        vel = np.vstack([start[part], start[part], series[0]])      # at rest (or v0) before
        acc = np.diff(vel, axis=0) / dt
        jerk = np.diff(acc, axis=0) / dt
        series += [acc[1:], jerk]
    return out


@pytest.fixture(autouse=True, scope="session")
def _outputs_in_a_scratch_folder(tmp_path_factory):
    """Commands run without --out write under $CDMP_OUTPUT (default ~/cdmp-output): a scratch
    folder for the test session, never the user's home."""
    old = os.environ.get("CDMP_OUTPUT")
    os.environ["CDMP_OUTPUT"] = str(tmp_path_factory.mktemp("cdmp-output"))
    yield
    if old is None:
        os.environ.pop("CDMP_OUTPUT", None)
    else:
        os.environ["CDMP_OUTPUT"] = old

"""Skills from several demonstrations (issue #22, part 1): ``cdmp.fit([demo, ...])``.

Expectations are derived from single-demonstration fits run here with the same settings, never
from numbers that depend on the fit defaults. RoboTasks9 (shared data) at N = 10; every
demonstration is fitted once per module and reused.
"""

import json
import warnings

import numpy as np
import pytest

import cdmp
from cdmp import quaternion as Q
from cdmp.app import builtin, cli
from cdmp.fitting.align import align_demonstrations, dtw_path
from cdmp.fitting.multi import MAX_MISALIGNMENT
from cdmp.fitting.targets import rmse
from cdmp.io import data_dir

DATA = data_dir(required=False)
needs_data = pytest.mark.skipif(DATA is None or not (DATA / "robotasks9").is_dir(),
                                reason="shared RoboTasks9 data not found (set CDMP_DATA)")
TASKS = ("openbox", "pouring", "bottle2shelf")
#: Held-out cases (of 9) on which the 8-demonstration model must win (issue #22: >= 8 of 9).
MIN_WINS = 8
#: Replay step of the held-out comparisons (s); the RMSE is taken on the demonstration's samples.
DT = 0.005


def robotasks(task):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cdmp.CdmpWarning)
        return [cdmp.Demonstration.from_robotasks(DATA / "robotasks9" / f"{task}.npy", index=i)
                for i in range(9)]


def replay_rmse(model, demo):
    """Position (m) and orientation (rad) RMSE of ``model`` replayed with ``demo``'s start, goal
    and duration, on ``demo``'s time base."""
    tr = model.rollout(demo.position[0], demo.orientation[0], demo.position[-1], demo.orientation[-1],
                       time_scale=demo.duration / model.tau_d, duration=demo.duration, dt=DT)
    t = demo.t - demo.t[0]
    p = np.column_stack([np.interp(t, tr.t, tr.position[:, k]) for k in range(3)])
    q = Q.normalize(np.column_stack([np.interp(t, tr.t, tr.orientation[:, k]) for k in range(4)]))
    return rmse(np.linalg.norm(p - demo.position, axis=1)), rmse(Q.angle_between(q, demo.orientation))


@pytest.fixture(scope="module")
def loo():
    """task -> (multi (9, 2), singles (9, 8, 2)): RMSE of the 8-demo model and of each single other
    demo's model, replayed with the held-out demonstration's start, goal and duration."""
    out = {}
    for task in TASKS:
        demos = robotasks(task)
        singles = [cdmp.fit(d) for d in demos]
        multi, single = [], []
        for i, d in enumerate(demos):
            model = cdmp.fit([e for j, e in enumerate(demos) if j != i])
            multi.append(replay_rmse(model, d))
            single.append([replay_rmse(singles[j], d) for j in range(9) if j != i])
        out[task] = np.array(multi), np.array(single)
    return out


@needs_data
@pytest.mark.parametrize("task", TASKS)
def test_leave_one_out_beats_single_demonstration_models(loo, task):
    """Issue #22 Must show 1, as met (docs/multi.md): the model of 8 demonstrations reproduces the
    ninth (position and orientation RMSE) better than a model of a single other demonstration
    does on average (the mean RMSE of the 8 single models) on >= 8 of 9 held-out cases, and better
    than the median single model on >= 7 of 9."""
    multi, single = loo[task]
    for c, what in enumerate(("position", "orientation")):
        med = np.median(single[:, :, c], axis=1)
        avg = single[:, :, c].mean(axis=1)
        assert int(np.sum(multi[:, c] < avg)) >= MIN_WINS, (task, what, multi[:, c], avg)
        assert int(np.sum(multi[:, c] < med)) >= MIN_WINS - 1, (task, what, multi[:, c], med)
        assert multi[:, c].mean() < avg.mean()


@needs_data
@pytest.mark.parametrize("task", TASKS)
def test_the_strict_reading_is_out_of_reach_of_any_average_on_this_data(task):
    """Issue #22 Must show 1, the strict reading (better than *every* single other demonstration), is
    not met, and this is why (docs/multi.md): RoboTasks9 demonstrations come in near-duplicate
    pairs. On the raw recordings, without any DMP, the mean of the other 8 (same sample index)
    is closer to the held-out one than its nearest other demonstration on at most 3 of 9, so no
    averaging model can win on >= 8 of 9; nor can one conditioned on the start and goal the
    replay is given (they do not tell which other demonstration is the near-duplicate)."""
    P = np.stack([d.position for d in robotasks(task)])                    # (9, T, 3)
    wins = 0
    for i in range(9):
        others = np.delete(P, i, axis=0)
        err = [rmse(np.linalg.norm(X - P[i], axis=-1)) for X in [others.mean(axis=0), *others]]
        wins += err[0] < min(err[1:])
    assert wins <= 3, (task, wins)
    # nor an average conditioned on the task the replay is given (start and goal): weights
    # exp(-|c_j - c_i|² / 2h²) on the other demonstrations' [start, goal] positions, each one
    # shifted linearly onto the held-out start and goal, at bandwidths from 1 cm to 1 m
    s = np.linspace(0.0, 1.0, P.shape[1])[:, None]
    ctx = np.hstack([P[:, 0], P[:, -1]])
    for h in (0.01, 0.02, 0.05, 0.1, 1.0):
        wins = 0
        for i in range(9):
            o = [j for j in range(9) if j != i]
            X = np.stack([P[j] + (P[i, 0] - P[j, 0]) * (1 - s) + (P[i, -1] - P[j, -1]) * s for j in o])
            err = [rmse(np.linalg.norm(x - P[i], axis=-1)) for x in X]
            w = np.exp(-np.sum((ctx[o] - ctx[i]) ** 2, axis=1) / (2 * h * h))
            mean = np.tensordot(w / w.sum(), X, axes=1)
            wins += rmse(np.linalg.norm(mean - P[i], axis=-1)) < min(err)
        assert wins <= 3, (task, h, wins)


@pytest.fixture(scope="module")
def openbox9():
    return robotasks("openbox") if DATA is not None else None


@pytest.fixture(scope="module")
def model9(openbox9):
    return cdmp.fit(openbox9)


def _motion(model, goal_orientation):
    """The nominal reproduction as (T, 6): position (m) and 2 log(q_g q̄) (rad)."""
    tr = model.rollout(dt=0.01)
    return np.hstack([tr.position, Q.log_error(goal_orientation[None], tr.orientation)])


@needs_data
def test_covariance_samples_stay_within_the_demonstrated_envelope(model9):
    """"Within", precisely (docs/multi.md): (1) every sampled weight vector lies in the affine span
    of the demonstrations' weight vectors (to rounding); (2) rolled out over the nominal task, no
    sample's motion is farther from the model's mean motion (RMS over the motion, position and
    orientation separately) than twice the farthest demonstration's, and at least half of them
    are not farther than the farthest demonstration's; (3) every sample starts at the nominal
    start and ends at the nominal goal (<= 1 mm, 1e-3 rad), inside the demonstrated start and goal
    boxes of Envelope.from_demonstrations."""
    m = model9
    W = np.array(m.fit_info["demo_weights"])
    mean = m.weight_vector()
    np.testing.assert_allclose(W.mean(axis=0), mean, rtol=1e-9, atol=1e-9 * np.abs(mean).max())
    samples = m.sample(200, np.random.default_rng(7))
    S = np.array([s.weight_vector() for s in samples])
    basis, *_ = np.linalg.lstsq((W - mean).T, (S - mean).T, rcond=None)
    np.testing.assert_allclose((W - mean).T @ basis, (S - mean).T, atol=1e-6 * np.abs(S - mean).max())
    qg = m.goal_orientation
    mu = _motion(m, qg)
    demo_dev = np.array([[rmse(np.linalg.norm((_motion(m.with_weights(w), qg) - mu)[:, b], axis=1))
                          for b in (slice(0, 3), slice(3, 6))] for w in W])
    samp = [_motion(s, qg) for s in samples]
    dev = np.array([[rmse(np.linalg.norm((r - mu)[:, b], axis=1)) for b in (slice(0, 3), slice(3, 6))]
                    for r in samp])
    far = demo_dev.max(axis=0)
    assert (dev <= 2 * far).all(), dev.max(axis=0) / far
    assert ((dev <= far).mean(axis=0) >= 0.5).all(), (dev <= far).mean(axis=0)
    for r in samp[:20]:
        assert np.linalg.norm(r[-1, :3] - m.goal_position) <= 1e-3
        assert np.linalg.norm(r[-1, 3:]) <= 1e-3
        np.testing.assert_allclose(r[0, :3], m.start_position, atol=1e-12)


@needs_data
def test_sample_draws_from_the_weight_distribution(model9):
    m = model9
    D = 60
    assert m.weight_covariance.shape == (D, D)
    np.testing.assert_allclose(m.weight_covariance, m.weight_covariance.T)
    rank = np.linalg.matrix_rank(m.weight_covariance, tol=1e-9 * np.abs(m.weight_covariance).max())
    assert rank == 8                                   # n - 1 demonstrations' deviations
    a = m.sample(3, 42)
    b = m.sample(3, np.random.default_rng(42))
    assert all(np.array_equal(x.weight_vector(), y.weight_vector()) for x, y in zip(a, b))
    assert all(x.weight_covariance is None and x.tau_d == m.tau_d for x in a)
    S = np.array([s.weight_vector() for s in m.sample(4000, 1)])
    scale = np.sqrt(np.diag(m.weight_covariance))
    assert np.all(np.abs(S.mean(axis=0) - m.weight_vector()) <= 5 * scale / np.sqrt(4000) + 1e-12)
    C = np.cov(S, rowvar=False)
    assert np.abs(C - m.weight_covariance).max() <= 0.15 * np.abs(m.weight_covariance).max()
    assert m.sample(0) == []


@needs_data
def test_model_carries_the_mean_task(openbox9, model9):
    m = model9
    np.testing.assert_allclose(m.start_position, np.mean([d.position[0] for d in openbox9], axis=0))
    np.testing.assert_allclose(m.goal_position, np.mean([d.position[-1] for d in openbox9], axis=0))
    assert m.tau_d == pytest.approx(np.mean([d.duration for d in openbox9]))
    for end, q in ((0, m.start_orientation), (-1, m.goal_orientation)):
        qs = np.array([d.orientation[end] for d in openbox9])
        assert Q.angle_between(q, Q.mean(qs)) < 1e-9 and abs(np.linalg.norm(q) - 1) < 1e-12
        # the mean rotation: no demonstrated one is closer to all of them (sum of squared chords)
        chord = lambda c, qs=qs: np.sum(1 - (qs @ c) ** 2)  # noqa: E731
        assert all(chord(q) <= chord(c) + 1e-12 for c in qs)
    info = m.fit_info
    assert info["n_demonstrations"] == 9 and info["align"] == "dtw"
    assert max(info["alignment_residual"]) <= MAX_MISALIGNMENT


def _noisy_copies(demo, n, scale, seed=0):
    """``n`` copies of ``demo`` whose positions carry a smooth random offset (same timing)."""
    rng = np.random.default_rng(seed)
    s = np.sin(np.pi * (demo.t - demo.t[0]) / demo.duration)[:, None]
    return [cdmp.Demonstration(demo.t, demo.position + scale * s * rng.standard_normal(3), demo.orientation)
            for _ in range(n)]


def test_identical_demonstrations_give_the_single_fit_with_any_settings():
    """Settings pass through (DMP parameters, objective): identical demonstrations give the single
    fit's weights and a zero covariance, whatever the settings."""
    demo = builtin.demonstration("paper_fig7")
    for kw in ({}, {"alpha_z": 40.0, "beta_z": 10.0, "objective": "trajectory"}, {"n_basis": 7}):
        one = cdmp.fit(demo, **kw)
        many = cdmp.fit([demo, demo, demo], **kw)
        assert many.params == one.params
        np.testing.assert_allclose(many.weight_vector(), one.weight_vector(), rtol=1e-6,
                                   atol=1e-6 * np.abs(one.weight_vector()).max())
        assert np.abs(many.weight_covariance).max() <= 1e-9 * np.abs(one.weight_vector()).max() ** 2


def test_single_element_list_is_a_single_fit():
    demo = builtin.demonstration("paper_fig7")
    one, lst = cdmp.fit(demo), cdmp.fit([demo])
    np.testing.assert_array_equal(one.weight_vector(), lst.weight_vector())
    assert lst.weight_covariance is None and "n_demonstrations" not in lst.fit_info
    with pytest.raises(cdmp.InvalidParameterError, match="several demonstrations"):
        lst.sample(3)


def test_position_only_demonstrations():
    demo = builtin.demonstration("paper_fig4")
    demos = _noisy_copies(demo, 4, 0.01)
    m = cdmp.fit(demos, align="none")
    assert not m.has_orientation and m.weight_covariance.shape == (30, 30)
    tr = m.rollout()
    assert np.linalg.norm(tr.position[-1] - m.goal_position) < 1e-3


def test_demonstrations_of_different_durations():
    """The nominal duration is the mean; Envelope.from_demonstrations spans the durations' ratios;
    a demonstration of half the pace of another is aligned onto the same phase."""
    demo = builtin.demonstration("paper_fig7")
    slow = cdmp.Demonstration(demo.t * 1.5, demo.position, demo.orientation)
    m = cdmp.fit([demo, slow])
    assert m.tau_d == pytest.approx(1.25 * demo.duration)
    env = cdmp.Envelope.from_demonstrations([demo, slow])
    assert env.time_scale == pytest.approx((0.8, 1.2))
    # same shape, different pace: the same weights as a single fit of the shape (zero covariance)
    one = cdmp.fit(demo)
    np.testing.assert_allclose(m.weight_vector(), one.weight_vector(), rtol=1e-6,
                               atol=1e-6 * np.abs(one.weight_vector()).max())
    with pytest.raises(cdmp.InvalidParameterError, match="several demonstrations"):
        cdmp.fit(demo, align="dtw")


def test_hemispheres_are_made_consistent():
    demo = builtin.demonstration("paper_fig7")
    demos = _noisy_copies(demo, 3, 0.005)
    flipped = [demos[0], cdmp.Demonstration(demos[1].t, demos[1].position, -demos[1].orientation), demos[2]]
    a, b = cdmp.fit(demos), cdmp.fit(flipped)
    np.testing.assert_allclose(b.weight_vector(), a.weight_vector(), rtol=1e-9,
                               atol=1e-9 * np.abs(a.weight_vector()).max())
    assert Q.angle_between(a.goal_orientation, b.goal_orientation) < 1e-9


def test_mixed_orientation_and_bad_lists_are_refused():
    demo = builtin.demonstration("paper_fig7")
    with pytest.raises(cdmp.IncompatibleDemonstrationsError, match="no orientation"):
        cdmp.fit([demo, cdmp.Demonstration(demo.t, demo.position)])
    with pytest.raises(cdmp.InvalidParameterError, match="empty"):
        cdmp.fit([])
    with pytest.raises(cdmp.InvalidParameterError, match=r"demos\[1\]"):
        cdmp.fit([demo, "demo.csv"])
    with pytest.raises(cdmp.InvalidParameterError, match="align"):
        cdmp.fit([demo, demo], align="warp")
    with pytest.raises(cdmp.CdmpError):
        cdmp.fit([demo, demo], max_misalignment=-1)


@needs_data
@pytest.mark.parametrize("mix", [(8, 1), (4, 4)])
def test_demonstrations_of_different_skills_are_refused(openbox9, mix):
    pouring = robotasks("pouring")
    demos = openbox9[:mix[0]] + pouring[:mix[1]]
    with pytest.raises(cdmp.IncompatibleDemonstrationsError, match="separate models") as e:
        cdmp.fit(demos)
    assert max(e.value.residual) > MAX_MISALIGNMENT
    assert isinstance(e.value, cdmp.CdmpError)


def test_dtw_recovers_a_known_time_warp():
    """A demonstration replayed with a known monotone time warp is aligned back onto the original
    timeline; the DTW path is monotone from (0, 0) to the end."""
    demo = builtin.demonstration("paper_fig7")
    u = (demo.t - demo.t[0]) / demo.duration
    warp = u + 0.15 * np.sin(np.pi * u) * (1 - u)          # slow at first, then fast; w(0)=0, w(1)=1
    p = np.column_stack([np.interp(warp, u, demo.position[:, k]) for k in range(3)])
    q = Q.normalize(np.column_stack([np.interp(warp, u, demo.orientation[:, k]) for k in range(4)]))
    warped = cdmp.Demonstration(demo.t, p, q)
    al = align_demonstrations([demo, warped], "dtw")
    a, b = al.demos
    gap = np.linalg.norm(a.position - b.position, axis=1).max()
    raw = np.linalg.norm(demo.position - warped.position, axis=1).max()
    assert gap < 0.1 * raw, (gap, raw)
    path = dtw_path(np.linspace(0, 1, 50)[:, None], np.linspace(0, 1, 70)[:, None] ** 2)
    assert tuple(path[0]) == (0, 0) and tuple(path[-1]) == (49, 69)
    assert (np.diff(path, axis=0) >= 0).all() and (np.diff(path, axis=0).sum(axis=1) >= 1).all()


def test_dtw_keeps_the_shape_and_speed_of_differently_paced_demonstrations():
    """One motion replayed at different paces: DTW averages the shape and the pace (the model's
    path within a small fraction of the unaligned average's distance from the original, its peak
    speed close to the demonstrations'); without alignment the average is blurred and slow."""
    demo = builtin.demonstration("paper_fig7")
    u = (demo.t - demo.t[0]) / demo.duration
    demos = []
    for a in (-0.3, -0.15, 0.1, 0.25, 0.3):
        w = u + 2 * a * np.sin(np.pi * u) * (1 - u)
        p = np.column_stack([np.interp(w, u, demo.position[:, k]) for k in range(3)])
        q = Q.normalize(np.column_stack([np.interp(w, u, demo.orientation[:, k]) for k in range(4)]))
        demos.append(cdmp.Demonstration(demo.t, p, q))
    peak = np.mean([np.linalg.norm(d.velocity, axis=1).max() for d in demos])
    out = {}
    for al in ("dtw", "none"):
        tr = cdmp.fit(demos, align=al).rollout(dt=0.002)
        k = np.linspace(0, len(tr.t) - 1, 300).astype(int)
        kk = np.linspace(0, demo.n_samples - 1, 300).astype(int)
        path = dtw_path(tr.position[k], demo.position[kk])
        shape = rmse(np.linalg.norm(tr.position[k][path[:, 0]] - demo.position[kk][path[:, 1]], axis=1))
        out[al] = shape, tr.speed.max() / peak
    assert out["dtw"][0] < 0.25 * out["none"][0], out
    assert abs(out["dtw"][1] - 1) < abs(out["none"][1] - 1), out


def test_covariance_survives_save_and_load(tmp_path):
    demo = builtin.demonstration("paper_fig7")
    m = cdmp.fit(_noisy_copies(demo, 4, 0.01))
    m.save(tmp_path / "m.json")
    back = cdmp.CompositeDMP.load(tmp_path / "m.json")
    scale = np.abs(m.weight_covariance).max()
    np.testing.assert_allclose(back.weight_covariance, m.weight_covariance, rtol=0, atol=1e-12 * scale)
    cdmp.fit(demo).save(tmp_path / "one.json")
    one = json.loads((tmp_path / "one.json").read_text())
    assert "weight_covariance" not in one                # single fits: the file format is unchanged
    assert cdmp.CompositeDMP.load(tmp_path / "one.json").weight_covariance is None
    d = json.loads((tmp_path / "m.json").read_text())
    F = np.array(d["weight_covariance_factor"])            # stored as a factor of rank n - 1
    assert F.shape == (60, 3)
    for bad, fragment in (([[1.0, 2.0]], "shape"), ((F * np.nan).tolist(), "non-finite")):
        d["weight_covariance_factor"] = bad
        (tmp_path / "bad.json").write_text(json.dumps(d))
        with pytest.raises(cdmp.ModelFileError, match=fragment):
            cdmp.CompositeDMP.load(tmp_path / "bad.json")


@needs_data
def test_envelope_from_demonstrations_feeds_certify_and_the_constrained_fit():
    demos = robotasks("pouring")[:3]
    env = cdmp.Envelope.from_demonstrations(demos)
    for d in demos:
        for box, p in ((env.start_box, d.position[0]), (env.goal_box, d.position[-1])):
            assert (box[0] <= p).all() and (p <= box[1]).all()
    m = cdmp.fit(demos)
    ang = Q.angle_between(np.array([d.orientation[-1] for d in demos]), m.goal_orientation)
    assert env.goal_rotation == pytest.approx(ang.max(), abs=1e-9)
    assert env.time_scale == (1.0, 1.0)
    lstsq_peak = cdmp.certify(m, cdmp.Limits(linear_velocity=10.0), env).peak["linear_velocity"]
    lim = cdmp.Limits(linear_velocity=0.95 * lstsq_peak)
    assert not cdmp.certify(m, lim, env).holds
    constrained = cdmp.fit(demos, method="nlp", limits=lim, envelope=env)
    assert constrained.weight_covariance is not None
    cert = cdmp.certify(constrained, lim, env)
    assert cert.holds, cert.peak
    with pytest.raises(cdmp.InvalidParameterError):
        cdmp.Envelope.from_demonstrations([])


def test_problem_file_with_several_demonstration_files_through_the_cli(tmp_path, capsys):
    """``[demo] files = [...]`` -> the multi-demonstration fit through ``cdmp fit`` / ``cdmp solve``
    (``[demo] indices`` on RoboTasks9: problems/robotasks_openbox_multi.toml, solved by test_cli)."""
    demo = builtin.demonstration("paper_fig7")
    names = []
    for i, d in enumerate(_noisy_copies(demo, 3, 0.01)):
        d.to_csv(tmp_path / f"d{i}.csv")
        names.append(f"d{i}.csv")
    prob = tmp_path / "p.toml"
    prob.write_text(f'[demo]\nfiles = {json.dumps(names)}\n[fit]\nalign = "none"\n'
                    '[limits]\nlinear_velocity = 0.5\nangular_velocity = 2.0\n[envelope]\ndemonstrated = true\n')
    code = cli.main(["fit", str(prob), "--out", str(tmp_path / "m.json")])
    assert code == 0, capsys.readouterr().err
    m = cdmp.CompositeDMP.load(tmp_path / "m.json")
    assert m.fit_info["n_demonstrations"] == 3 and m.weight_covariance is not None
    code = cli.main(["solve", str(prob), "--out", str(tmp_path / "out"), "--no-plots"])
    assert code == 0, capsys.readouterr().err
    rep = json.loads((tmp_path / "out" / "report.json").read_text())
    assert rep["fit"]["n_demonstrations"] == 3 and rep["certificate"]["holds"]
    assert rep["problem"]["demo"]["files"] == names


@pytest.mark.parametrize("demo_table,field", [
    ('file = "d.npy"\nindex = 0\nindices = [0, 1]', "demo.indices"),
    ('file = "d.csv"\nindices = [0, 1]', "demo.indices"),
    ('files = ["d.csv", "nope.csv"]', "demo.files"),
    ('files = ["d.csv"]\nindex = 1', "demo.index"),
    ('file = "d.npy"\nindices = []', "demo.indices"),
    ('file = "d.npy"\nindices = [1, 1]', "demo.indices"),
    ('builtin = "paper_fig7"\nindices = [0, 1]', "demo.indices"),
])
def test_bad_multi_demo_tables_name_the_field(tmp_path, capsys, demo_table, field):
    demo = builtin.demonstration("paper_fig7")
    demo.to_csv(tmp_path / "d.csv")
    np.save(tmp_path / "d.npy", np.concatenate([demo.position * 100, demo.orientation], axis=1)[None])
    prob = tmp_path / "p.toml"
    prob.write_text(f"[demo]\n{demo_table}\n")
    code = cli.main(["check", str(prob)])
    err = capsys.readouterr().err
    assert code != 0 and field in err and "Traceback" not in err, err


def test_multi_only_fit_keys_need_several_demonstrations(tmp_path, capsys):
    prob = tmp_path / "p.toml"
    prob.write_text('[demo]\nbuiltin = "paper_fig7"\n[fit]\nalign = "dtw"\n')
    code = cli.main(["check", str(prob)])
    err = capsys.readouterr().err
    assert code != 0 and "fit.align" in err and "several demonstrations" in err

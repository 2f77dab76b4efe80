"""Progress a user sees (issue #20): the one-time C compilation is announced, silent with --quiet."""

import casadi as ca
import numpy as np

from cdmp import progress
from cdmp.app import cli
from cdmp.model import compiled


def _tiny(name):
    x = ca.SX.sym("x", 2)
    return ca.Function(name, [x], [ca.sumsqr(x) + 1.0])


def test_a_cache_miss_is_announced_once(tmp_path, monkeypatch):
    monkeypatch.setenv("CDMP_CACHE_DIR", str(tmp_path))
    compiled.forget_loaded()
    said = []
    old = progress.set_listener(said.append)
    try:
        f = compiled.compile_function(_tiny("cdmp_test_notice"))
        assert f.backend == "compiled" or said == []          # no compiler: interpreted, nothing said
        if f.backend == "compiled":
            assert len(said) == 1 and "cdmp_test_notice" in said[0] and str(tmp_path) in said[0]
            compiled.forget_loaded()
            compiled.compile_function(_tiny("cdmp_test_notice"))   # from the disk cache: silent
            assert len(said) == 1
        np.testing.assert_allclose(f(np.array([1.0, 2.0]))[0], 6.0)
    finally:
        progress.set_listener(old)
        compiled.forget_loaded()


def test_the_cli_prints_it_on_stderr_and_restores_the_listener(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("CDMP_CACHE_DIR", str(tmp_path / "cache"))
    compiled.forget_loaded()
    before = progress.set_listener(None)
    try:
        code = cli.main(["fit", "--builtin", "paper_fig4", "--out", str(tmp_path / "m.json"),
                         "--set", "dmp.n_basis=7"])
        err = capsys.readouterr().err
        assert code == 0
        if compiled.compiler() is not None:
            assert "compiling cdmp_" in err and "once; cached in" in err
        assert progress.set_listener(None) is None          # restored after the command
        compiled.forget_loaded()
        monkeypatch.setenv("CDMP_CACHE_DIR", str(tmp_path / "cache2"))
        code = cli.main(["-q", "fit", "--builtin", "paper_fig4", "--out", str(tmp_path / "m2.json"),
                         "--set", "dmp.n_basis=7"])
        assert code == 0 and capsys.readouterr().err == ""
    finally:
        progress.set_listener(before)
        compiled.forget_loaded()


def test_the_nlp_fit_and_certification_report_their_milestones():
    """cdmp.progress: silent by default; with a listener, the constrained fit says each round and
    envelope check, certification each part."""
    import cdmp
    from cdmp import progress
    from cdmp.app.builtin import demonstration
    from cdmp.progress import COMPILING

    demo = demonstration("paper_fig4")
    said = []
    lims = cdmp.Limits(linear_velocity=0.2)
    env = cdmp.Envelope(goal_box=([0.6, 0.0, 0.3], [0.62, 0.02, 0.32]))

    def hear(s):                 # a cold cache adds "compiling ..." lines: not milestones
        if not s.startswith(COMPILING):
            said.append(s)

    with progress.listening(hear):
        model = cdmp.fit(demo, n_basis=10, method="nlp", limits=lims, envelope=env, preset="paper")
        n_fit = len(said)
        cdmp.certify(model, lims, env)
    assert n_fit >= 4 and all(s.startswith("nlp fit: ") for s in said[:n_fit])
    assert any("envelope checked" in s for s in said[:n_fit])
    assert said[n_fit].startswith("certify: ") and said[-1].startswith("certify: rollouts done")
    before = len(said)
    cdmp.certify(model, lims, env)                    # no listener: nothing said
    assert len(said) == before and progress.set_listener(None) is None

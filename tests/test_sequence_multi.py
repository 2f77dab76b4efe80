"""Several demonstrations per segment of a ``[[sequence]]`` problem (``demo = {file, indices}``).

The segment is fitted as the single-primitive path fits ``[demo] indices`` (cdmp.fit of the
demonstrations, aligned; its nominal task their mean): the model written for the segment is the
one ``cdmp.fit([demos...])`` gives with the problem's options, and the sequence still runs with
every bound and reaches the final goal.
"""

import json

import numpy as np
import pytest

import cdmp
from cdmp.app import cli

from conftest import ROOT, assert_solve_refuses, robotasks_path

PROBLEM = ROOT / "problems" / "robotasks_reach_pour_sequence.toml"
INDICES = [0, 1, 2]
MULTI = PROBLEM.read_text().replace('pan2stove.npy", index = 0,', f'pan2stove.npy", indices = {INDICES},', 1)


def test_segment_with_several_demonstrations_is_their_fit(tmp_path, capsys):
    assert MULTI != PROBLEM.read_text()
    # [fit] align is shared: it applies to the segment with several demonstrations, not the other
    path = tmp_path / "multi.toml"
    path.write_text(MULTI.replace('method = "lstsq"', 'method = "lstsq"\nalign = "dtw"'))
    out = tmp_path / "out"
    argv = ["solve", str(path), "--out", str(out), "--no-plots", "--quiet", "--set", "certify.effort=0.1"]
    assert cli.main(argv) == 0, capsys.readouterr().err          # (the certificate is not what is tested here)
    report = json.loads((out / "report.json").read_text())
    seq, plan = report["sequence"], report["plan"]
    assert seq[0]["fit"]["n_demonstrations"] == len(INDICES) and seq[1]["fit"]["n_demonstrations"] == 1
    assert seq[0]["demo"]["indices"] == INDICES
    # the written model is cdmp.fit of the three demonstrations (cm -> m, 10 s each, as the table says)
    demos = [cdmp.Demonstration.from_robotasks(robotasks_path("pan2stove"), index=i, duration=10.0) for i in INDICES]
    direct = cdmp.fit(demos, n_basis=20, align="dtw")
    got = cdmp.CompositeDMP.load(out / "model_0.json")
    np.testing.assert_allclose(got.weights_position, direct.weights_position, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got.weights_orientation, direct.weights_orientation, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got.start_position, direct.start_position, atol=1e-15)
    assert got.tau_d == pytest.approx(direct.tau_d, rel=1e-15)
    # ... which differs from demonstration 0's own model (the test can tell them apart)
    one = cdmp.CompositeDMP.load(out / "model_1.json")
    assert one.fit_info.get("n_demonstrations", 1) == 1
    alone = cdmp.fit(demos[0], n_basis=20)
    assert np.abs(got.weights_position - alone.weights_position).max() > 1e-3 * np.abs(alone.weights_position).max()
    # the sequence runs as with one demonstration per segment
    assert plan["limit_violations"] == 0 and plan["goal_reached"] and len(plan["switch_times"]) == 1
    assert seq[0]["switch_distance"] <= report["problem"]["sequence"][0]["switch_radius"]


def test_bad_multi_demo_segments_exit_1_with_one_line(tmp_path, capsys):
    cases = {
        "both": (MULTI.replace("indices = [0, 1, 2]", "indices = [0, 1, 2], index = 0"), "sequence[0].demo.indices"),
        "align_alone": (PROBLEM.read_text().replace('method = "lstsq"', 'method = "lstsq"\nalign = "dtw"'),
                        "sequence[i].demo.indices"),
        "bad_index": (MULTI.replace("indices = [0, 1, 2]", "indices = [0, 1, 99]"), "sequence[0].demo"),
    }
    assert_solve_refuses(cases, tmp_path, capsys, "--quiet")

"""Batches (``cdmp.app.batch``, ``cdmp batch``): rows equal to ``solve`` alone, on a 2-worker Dask
LocalCluster; a worker killed mid-batch; resume after an interruption and a torn line; error rows."""

import json
import os
import signal
import subprocess
import sys

import cloudpickle
import pytest

import cdmp
from cdmp.app import batch, cli
from cdmp.app.problem import problem_from_dict
from cdmp.app.report import solve
from cdmp.errors import OutputError
from cdmp.io import jsonable

from conftest import ROOT, robotasks_path

TASKS = ("openbox", "pouring", "bottle2shelf")
TEMPLATE = {"demo": {"builtin": "paper_fig7"}, "dmp": {"n_basis": 10},
            "limits": {"linear_velocity": 0.25, "angular_velocity": 1.0},
            "task": {"duration": 2.0, "dt": 0.004}}
TEMPLATE_TOML = """[demo]
builtin = "paper_fig7"
[dmp]
n_basis = 10
[limits]
linear_velocity = 0.25
angular_velocity = 1.0
[task]
duration = 2.0
dt = 0.004
"""


def strip(o):
    """``o`` without timings (every ``seconds`` key)."""
    if isinstance(o, dict):
        return {k: strip(v) for k, v in o.items() if k != "seconds"}
    if isinstance(o, list):
        return [strip(v) for v in o]
    return o


def canon(rows):
    return sorted(json.dumps(strip(r), sort_keys=True) for r in rows)


def file_ids(out_dir):
    rows, _ = batch.read_results(os.path.join(out_dir, batch.RESULTS_FILE))
    return [r["id"] for r in rows]


def logging_runner(template, job, *rest):
    """:func:`batch.run_job`, logging each execution (one appended line per run) to ``job["log"]``."""
    fd = os.open(job["log"], os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    os.write(fd, (job["id"] + "\n").encode())
    os.close(fd)
    return batch.run_job(template, job, *rest)


def killing_runner(template, job, *rest):
    """Kills its own worker process (SIGKILL) the first time it runs the job marked ``kill``."""
    if job.get("kill") and not os.path.exists(job["kill"]):
        open(job["kill"], "w").close()
        os.kill(os.getpid(), signal.SIGKILL)
    return logging_runner(template, job, *rest)


@pytest.fixture(scope="module")
def client():
    cloudpickle.register_pickle_by_value(sys.modules[__name__])   # the runners above, by value
    with batch.local_client(2) as c:                               # what `cdmp batch --workers 2` starts
        yield c


def test_local_client_workers_run_without_the_profiler(client):
    import dask
    import distributed
    assert len(client.scheduler_info()["workers"]) == 2
    got = client.run(lambda: dask.config.get("distributed.worker.profile.enabled"))
    assert sorted(got.values()) == [False, False]
    # the setting is the workers' only: this process keeps its own
    assert dask.config.get("distributed.worker.profile.enabled") is not False
    assert isinstance(client, distributed.Client)


@pytest.fixture(scope="module")
def jobs27():
    jobs = batch.jobs_from(TEMPLATE, [str(robotasks_path(t)) for t in TASKS])
    assert len(jobs) == 27
    return jobs


def test_jobs_from_product_and_ids():
    jobs = batch.jobs_from(TEMPLATE, [str(robotasks_path("openbox")), "lasa:Angle:2"],
                           {"task.time_scale": [1.0, 1.5], "limits.linear_velocity": [0.2, 0.3]})
    assert len(jobs) == (9 + 1) * 4
    assert len({j["id"] for j in jobs}) == len(jobs)
    assert jobs[-1]["demo"] == {"lasa": "Angle", "index": 2}
    assert jobs[0]["set"] == {"task.time_scale": 1.0, "limits.linear_velocity": 0.2}
    again = batch.jobs_from(TEMPLATE, [str(robotasks_path("openbox")), "lasa:Angle:2"],
                            {"task.time_scale": [1.0, 1.5], "limits.linear_velocity": [0.2, 0.3]})
    assert [j["id"] for j in again] == [j["id"] for j in jobs]     # deterministic


def test_batch_27_demos_on_two_workers_equal_solve_alone(client, jobs27, tmp_path):
    rows = batch.run(TEMPLATE, jobs27, client=client, out_dir=tmp_path)
    assert len(rows) == 27 and not [r for r in rows if "error" in r]
    assert sorted(file_ids(tmp_path)) == sorted(j["id"] for j in jobs27)
    summary = json.loads((tmp_path / batch.SUMMARY_FILE).read_text())
    assert (summary["jobs"], summary["done"], summary["failed"], summary["skipped"]) == (27, 27, 0, 0)
    for job, row in zip(jobs27, rows):                             # all 27, each solved alone here
        assert row["id"] == job["id"] and row["demo"] == job["demo"]
        problem = problem_from_dict(batch.job_problem_dict(TEMPLATE, job))
        alone = jsonable(solve(problem, out_dir=None, plots=False))
        assert strip({k: row[k] for k in ("fit", "plan", "certificate")}) == \
            strip({k: alone[k] for k in ("fit", "plan", "certificate")})


def test_worker_killed_mid_batch_every_row_once(client, jobs27, tmp_path):
    log, marker = str(tmp_path / "runs.log"), str(tmp_path / "killed")
    jobs = [dict(j, log=log) for j in jobs27[:10]]
    jobs[3]["kill"] = marker
    rows = batch.run(TEMPLATE, jobs, client=client, out_dir=tmp_path / "out", runner=killing_runner)
    assert os.path.exists(marker)                                  # the worker did die
    assert not [r for r in rows if "error" in r]
    ids = file_ids(tmp_path / "out")
    assert sorted(ids) == sorted(j["id"] for j in jobs)            # every row, exactly once


def test_resume_runs_no_job_twice_and_ignores_a_torn_line(jobs27, tmp_path):
    jobs = jobs27[:6]
    whole = batch.run(TEMPLATE, jobs, out_dir=tmp_path / "whole")
    log = str(tmp_path / "runs.log")
    logged = [dict(j, log=log) for j in jobs]
    out = tmp_path / "resumed"
    batch.run(TEMPLATE, logged[:3], out_dir=out, runner=logging_runner)        # "interrupted" after 3
    with open(out / batch.RESULTS_FILE, "ab") as f:                            # and a torn last line
        f.write(b'{"id": "' + jobs[3]["id"].encode() + b'", "fit": {"rmse_po')
    with pytest.raises(OutputError, match="resume"):
        batch.run(TEMPLATE, logged, out_dir=out)
    rows = batch.run(TEMPLATE, logged, out_dir=out, resume=True, runner=logging_runner)
    runs = open(log).read().split()
    assert sorted(runs) == sorted(j["id"] for j in jobs)                      # no job ran twice
    final, _ = batch.read_results(out / batch.RESULTS_FILE)
    assert canon(final) == canon(whole) == canon(rows)
    summary = json.loads((out / batch.SUMMARY_FILE).read_text())
    assert (summary["jobs"], summary["done"], summary["skipped"]) == (6, 6, 3)


def test_broken_demo_is_an_error_row_and_the_batch_goes_on(tmp_path):
    broken = tmp_path / "broken.npy"
    broken.write_bytes(b"\x93NUMPY this is not an array")
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("t,x,y,z\n0,0,0,0\n1,nan,0\n")
    jobs = batch.jobs_from(TEMPLATE, [str(broken), str(bad_csv), str(robotasks_path("openbox"))])
    rows = batch.run(TEMPLATE, jobs[:4], out_dir=tmp_path / "out")
    assert [("error" in r) for r in rows] == [True, True, False, False]
    for r in rows[:2]:
        assert "\n" not in r["error"] and "demo.file" in r["error"]
    assert json.loads((tmp_path / "out" / batch.SUMMARY_FILE).read_text())["failed"] == 2


def test_cli_batch_serial_and_resume(tmp_path, capsys):
    problem = tmp_path / "p.toml"
    problem.write_text(TEMPLATE_TOML)
    out = tmp_path / "out"
    args = ["batch", str(problem), "--demos", str(robotasks_path("openbox")), "--out", str(out),
            "--workers", "0", "--sweep", "task.time_scale=1.0,1.5"]
    assert cli.main(args + ["--quiet"]) == 0
    assert len(file_ids(out)) == 18
    assert json.loads((out / batch.SUMMARY_FILE).read_text())["done"] == 18
    capsys.readouterr()
    assert cli.main(args + ["--resume", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)["summary"]
    assert (summary["jobs"], summary["skipped"], summary["failed"]) == (18, 18, 0)


@pytest.mark.parametrize("sweep", ["task.time_scale", "time_scale=1,2", "task.time_scale=", "task.nope=1,2"])
def test_cli_bad_sweep_exits_1_with_one_line(sweep, tmp_path, capsys):
    code = cli.main(["batch", "--demos", str(robotasks_path("openbox")), "--out", str(tmp_path / "o"),
                     "--workers", "0", "--sweep", sweep])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and err.startswith("cdmp: error: ") and "sweep" in err
    assert not (tmp_path / "o").exists()


def test_cli_import_loads_no_dask():
    code = "import cdmp.app.cli, sys; print([m for m in sys.modules if m.startswith(('dask', 'distributed'))])"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "[]"


def test_batch_is_reachable_as_cdmp_batch():
    """DESIGN §3 names the API ``cdmp.batch.run`` (dask is imported only when a client is used:
    test_cli_import_loads_no_dask)."""
    import cdmp
    from cdmp.app import batch
    assert cdmp.batch is batch and cdmp.batch.run is batch.run


def test_distributed_certification_is_the_serial_certificate(client):
    """Issue #18 item 4: cdmp.certify(..., client=) splits the rollouts over the workers and returns
    the serial certificate (exact-vertex and searched limits, samples and search rounds)."""
    from cdmp.app import builtin
    m = cdmp.fit(builtin.demonstration("paper_fig7"), n_basis=12)
    g = m.goal_position
    env = cdmp.Envelope(goal_box=(g - 0.02, g + 0.02), goal_rotation=0.2, time_scale=(1.0, 1.3))
    lim = cdmp.Limits(linear_velocity=0.3, angular_velocity=1.0, linear_acceleration=2.0)
    kw = dict(dt=0.005, samples=40, search_evals=24)
    serial = cdmp.certify(m, lim, env, **kw)
    dist = cdmp.certify(m, lim, env, client=client, **kw)
    a, b = serial.to_dict(), dist.to_dict()
    for d in (a, b):
        d.pop("seconds")
    assert a == b
    assert serial.method["linear_velocity"] == "exact-vertex" and serial.method["angular_velocity"] == "search"
    assert serial.n_scenarios > 64        # more than one batch: the split really happened


def test_summary_aggregates_obstacle_figures_only_when_there_are_obstacles():
    """summarize: the obstacle figures of the rows' plans (worst clearance = the smallest, worst counts
    = the largest), absent from summaries of batches without obstacles."""
    rows = [{"plan": {"final_position_error": 0.0, "min_obstacle_distance": d, "obstacle_violations": v,
                      "blocked_steps": b, "infeasible_steps": 0}, "certificate": {"holds": True}}
            for d, v, b in ((0.02, 0, 0), (0.005, 0, 12), (0.011, 0, 3))]
    m = batch.summarize(rows + [{"error": "x"}])["metrics"]
    assert m["plan.min_obstacle_distance"] == {"median": 0.011, "worst": 0.005, "n": 3}
    assert m["plan.blocked_steps"] == {"median": 3.0, "worst": 12.0, "n": 3}
    assert m["plan.obstacle_violations"]["worst"] == 0.0
    plain = batch.summarize([{"plan": {"final_position_error": 0.0}, "certificate": {"holds": True}}])
    assert not set(batch.OBSTACLE_METRICS) & set(plain["metrics"])
    assert set(batch.SUMMARY_METRICS) == set(plain["metrics"])

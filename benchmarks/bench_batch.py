"""Benchmark of cdmp batches (issue 18): jobs per second, serial loop against a Dask LocalCluster.

Jobs: the 27 demonstrations of RoboTasks9 openbox, pouring and bottle2shelf (N = 20, dt = 2 ms,
10 s plans, velocity limits). Three kinds of job:

- ``fit``: read the demonstration and fit it (the fit stage of ``cdmp solve``);
- ``fit+plan``: and plan the task with the QP-filtered planner;
- ``fit+plan+certify``: exactly ``cdmp solve`` without figures (:func:`cdmp.app.batch.run_job`).

Each is run as a serial loop in this process (``client=None``) and on a LocalCluster of 1 and of 2
single-threaded worker processes. Compile time is excluded: the on-disk cache is warmed first and
every worker runs a warm-up batch before it is timed; cluster start-up is not timed either.
Prints the table and, from the measured serial per-job cost, what a 100-core cluster would do with
10^5 jobs (assuming linear scaling).

Run from the repository root: ``python benchmarks/bench_batch.py``; ``--certify`` instead times one
large certification serially and with ``cdmp.certify(..., client=)`` on 2 workers (same certificate).
Environment: CDMP_BENCH_REPEATS (default 1: each timing is the best of this many runs).
"""

import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from cdmp.app import batch  # noqa: E402
from cdmp.app.fit_stage import fit_stage  # noqa: E402
from cdmp.app.plan_stage import plan_stage  # noqa: E402
from cdmp.app.problem import problem_from_dict  # noqa: E402
from cdmp.io import data_dir  # noqa: E402

TASKS = ("openbox", "pouring", "bottle2shelf")
TEMPLATE = {"demo": {"builtin": "paper_fig7"}, "dmp": {"n_basis": 20},
            "limits": {"linear_velocity": 0.25, "angular_velocity": 1.0},
            "task": {"duration": 10.0, "dt": 0.002}}
REPEATS = int(os.environ.get("CDMP_BENCH_REPEATS", "1"))


def _problem(template, job, base_dir):
    return problem_from_dict(batch.job_problem_dict(template, job), base_dir=base_dir)


def fit_runner(template, job, base_dir=None, figures_dir=None, source=""):
    problem = _problem(template, job, base_dir)
    _, sec = fit_stage(problem, problem.load_demonstration())
    return {"id": job["id"], "fit": sec}


def fit_plan_runner(template, job, base_dir=None, figures_dir=None, source=""):
    problem = _problem(template, job, base_dir)
    model, fit = fit_stage(problem, problem.load_demonstration())
    _, plan = plan_stage(model, problem, problem.make_limits())
    return {"id": job["id"], "fit": fit, "plan": plan}


KINDS = {"fit": fit_runner, "fit+plan": fit_plan_runner, "fit+plan+certify": batch.run_job}


def timed(jobs, runner, client):
    best = float("inf")
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        rows = batch.run(TEMPLATE, jobs, client=client, runner=runner)
        best = min(best, time.perf_counter() - t0)
        assert not [r for r in rows if "error" in r], rows
    return len(jobs) / best


def main():
    jobs = batch.jobs_from(TEMPLATE, [str(data_dir() / "robotasks9" / f"{t}.npy") for t in TASKS])
    for runner in KINDS.values():                    # warm the on-disk cache (compile once)
        batch.run(TEMPLATE, jobs[:1], runner=runner)
    rates = {k: {"serial": timed(jobs, r, None)} for k, r in KINDS.items()}
    for n in (1, 2):
        with batch.local_client(n) as client:        # what `cdmp batch --workers N` starts
            for runner in KINDS.values():            # every worker loads its compiled functions
                batch.run(TEMPLATE, jobs[:4 * n], client=client, runner=runner)
            for k, r in KINDS.items():
                rates[k][f"{n} worker(s)"] = timed(jobs, r, client)
    print(f"cdmp batch: {len(jobs)} jobs (RoboTasks9 {', '.join(TASKS)}; N = 20, dt = 2 ms, 10 s plans), "
          f"{os.cpu_count()} cores, best of {REPEATS}")
    print("| job | serial (jobs/s) | 1 worker (jobs/s) | 2 workers (jobs/s) | 2 workers / serial | s per job (serial) |")
    print("|---|---:|---:|---:|---:|---:|")
    for k, r in rates.items():
        print(f"| {k} | {r['serial']:.2f} | {r['1 worker(s)']:.2f} | {r['2 worker(s)']:.2f} | "
              f"{r['2 worker(s)'] / r['serial']:.2f}x | {1 / r['serial']:.3f} |")
    cost = 1 / rates["fit+plan+certify"]["serial"]
    print(f"\n10^5 fit+plan+certify jobs at {cost:.3f} s per job per core on a 100-core cluster (100 single-threaded "
          f"workers), assuming linear scaling: {1e5 * cost / 100:.0f} s = {1e5 * cost / 100 / 60:.1f} min "
          f"({1e5 * cost / 3600:.1f} core-hours)")


def certify_main():
    """One envelope certified serially and over a 2-worker LocalCluster (the same certificate)."""
    import cdmp
    from cdmp.app import builtin
    m = cdmp.fit(builtin.demonstration("paper_fig7"), n_basis=20)
    g = m.goal_position
    env = cdmp.Envelope(goal_box=(g - 0.03, g + 0.03), goal_rotation=0.3, time_scale=(1.0, 1.5))
    lim = cdmp.Limits(linear_velocity=0.3, angular_velocity=1.0, linear_acceleration=2.0, angular_acceleration=8.0)
    kw = dict(dt=0.002, samples=512, search_evals=60)
    cdmp.certify(m, lim, env, dt=0.002, samples=8, search_evals=4)              # compile / load
    t0 = time.perf_counter()
    serial = cdmp.certify(m, lim, env, **kw)
    ts = time.perf_counter() - t0
    with batch.local_client(2) as client:
        cdmp.certify(m, lim, env, client=client, dt=0.002, samples=64, search_evals=4)   # workers warm up
        t0 = time.perf_counter()
        dist = cdmp.certify(m, lim, env, client=client, **kw)
        td = time.perf_counter() - t0
    a, b = serial.to_dict(), dist.to_dict()
    a.pop("seconds"), b.pop("seconds")
    print(f"certify: {serial.n_scenarios} rollouts; serial {ts:.2f} s, 2 workers {td:.2f} s ({ts / td:.2f}x); "
          f"the same certificate: {a == b}; load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    certify_main() if "--certify" in sys.argv[1:] else main()

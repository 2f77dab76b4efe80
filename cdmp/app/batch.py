"""Batches: many fit -> plan -> certify jobs, serially or on Dask (DESIGN §2, docs/batch.md).

A *template* is a problem dict (the layout of a problem file, :func:`cdmp.app.problem.problem_from_dict`);
a *job* is plain data::

    {"id": "3f1c09a2b7e4",                          # optional: default job_id(job)
     "demo": {"file": "/data/openbox.npy", "index": 4},   # replaces the template's [demo]
     "set": {"task.time_scale": 1.5}}                # SECTION.KEY -> value, on top of the template

:func:`run_job` builds the job's problem and runs exactly what ``cdmp solve`` runs
(:func:`cdmp.app.report.solve`, figures off unless asked); it returns a *row*: the job identity
(``id``, ``demo``, ``set``) with the report's ``fit``, ``plan`` and ``certificate`` sections, or
``error`` with the one-line message of a :class:`cdmp.CdmpError`. :func:`run` runs a list of jobs
in-process (``client=None``) or on a ``distributed.Client`` (Dask is imported only then), appends the
rows to ``out_dir/results.jsonl`` as they complete, can resume, and writes ``out_dir/summary.json``.

Compiled code: a job never carries CasADi objects or models; each worker process builds its model
structures through :mod:`cdmp.model.compiled`, which keeps a per-process cache and an on-disk cache of
the generated C (``CDMP_CACHE_DIR``, default ``~/.cache/cdmp``, written atomically). So each model
structure is compiled at most once per machine (once per cluster on a shared cache folder) and loaded
once per worker process, whatever the number of jobs.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import itertools
import json
import os
import statistics
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from ..errors import CdmpError, InvalidParameterError, OutputError, ProblemError, one_line
from ..io import atomic_write_json, jsonable
from .problem import apply_overrides, problem_from_dict
from .report import solve

__all__ = ["run", "run_job", "jobs_from", "parse_sweep", "job_problem_dict", "job_id", "read_results",
           "summarize", "local_client", "WORKER_CONFIG", "RESULTS_FILE", "SUMMARY_FILE", "SUMMARY_METRICS",
           "OBSTACLE_METRICS"]

RESULTS_FILE = "results.jsonl"
SUMMARY_FILE = "summary.json"
#: The report figures aggregated in ``summary.json`` (median and worst = largest).
SUMMARY_METRICS = ("fit.rmse_position", "fit.rmse_orientation", "plan.final_position_error",
                   "plan.final_orientation_error", "plan.max_linear_speed", "plan.max_angular_speed",
                   "plan.limit_violations")
#: ... and, when the problems have obstacles, these (worst: the smallest distance, the most steps)
OBSTACLE_METRICS = ("plan.min_obstacle_distance", "plan.obstacle_violations", "plan.blocked_steps",
                    "plan.infeasible_steps")
#: Options of the template's ``[demo]`` carried over to the demonstrations of :func:`jobs_from`,
#: by the kind of source they apply to.
_DEMO_OPTIONS = {".npy": ("position_scale", "duration", "window"), ".csv": ("position_scale", "window"),
                 ".npz": ("position_scale", "window"), "lasa": ("window",)}
#: Dask retries of a job whose task raised something other than a CdmpError (e.g. MemoryError).
RETRIES = 2
#: Seconds between two progress messages.
_PROGRESS_EVERY = 1.0

Runner = Callable[..., dict]



# =========================================================================== jobs
def job_id(job: Mapping) -> str:
    """A short, deterministic id: 12 hex digits of the sha256 of the canonical JSON of ``demo`` and ``set``."""
    canon = json.dumps(jsonable({"demo": job.get("demo"), "set": job.get("set") or {}}),
                       sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canon.encode()).hexdigest()[:12]


def _demo_tables(template_demo: Mapping, source: str) -> list[dict]:
    """The ``[demo]`` tables of one ``--demos`` entry: a file (every demo of a ``.npy``) or ``lasa:NAME[:I]``."""
    if source.startswith("lasa:"):
        name, _, index = source[5:].partition(":")
        table = {"lasa": name, "index": int(index) if index.isdigit() else 0}
        return [{**table, **{k: template_demo[k] for k in _DEMO_OPTIONS["lasa"] if k in template_demo}}]
    path = os.path.abspath(os.path.expanduser(source))
    ext = os.path.splitext(path)[1].lower()
    opts = {k: template_demo[k] for k in _DEMO_OPTIONS.get(ext, ()) if k in template_demo}
    if ext != ".npy":
        return [{"file": path, **opts}]
    try:
        a = np.load(path, allow_pickle=False, mmap_mode="r")
        n = a.shape[0] if a.ndim == 3 else 1
    except (OSError, ValueError, EOFError, AttributeError):
        n = 1                                # unreadable: one job, whose row carries the error
    return [{"file": path, "index": i, **opts} for i in range(n)]


def jobs_from(template: Mapping, demo_files: Iterable[str], sweeps: Mapping[str, Sequence] | None = None
              ) -> list[dict]:
    """The jobs of every demonstration times every combination of swept values (Cartesian product).

    Parameters
    ----------
    template : the problem dict; its ``[demo]`` options (``position_scale``, ``duration``, ``window``)
        are carried over to the demonstrations they apply to
    demo_files : paths (``.csv``, ``.npz``, or ``.npy`` shaped (demos, samples, 7): one job per demo)
        and LASA names ``lasa:Angle`` (index 0) or ``lasa:Angle:3``
    sweeps : ``{"section.key": [v1, v2, ...]}``

    Returns
    -------
    list of jobs ``{"id", "demo", "set"}`` (plain dicts), demonstrations outermost.
    """
    tdemo = template.get("demo") or {}
    demos = [t for src in demo_files for t in _demo_tables(tdemo, os.fspath(src))]
    sweeps = dict(sweeps or {})
    for key, values in sweeps.items():
        if not isinstance(values, (list, tuple)) or not values:
            raise InvalidParameterError(f"sweep {key}: give a non-empty list of values, got {values!r}")
    combos = [dict(zip(sweeps, vs)) for vs in itertools.product(*sweeps.values())]
    jobs = []
    for demo in demos:
        for sets in combos:
            job = {"demo": demo, "set": sets}
            jobs.append({"id": job_id(job), **job})
    return jobs


def parse_sweep(item: str) -> tuple[str, list]:
    """``"SECTION.KEY=V1,V2,..."`` as ``(key, [v1, v2, ...])``; values are TOML literals (parsed as by
    :func:`cdmp.app.problem.apply_overrides`; bare words are strings),
    e.g. ``task.goal_position=[0.5,0,0.2],[0.6,0,0.2]``.

    Raises
    ------
    ProblemError : no ``=``, a key that is not SECTION.KEY, or no value.
    """
    key, eq, values = (s.strip() for s in item.partition("="))
    parts = key.split(".")
    if not eq or len(parts) != 2 or not all(parts) or not values:
        raise ProblemError(f"--sweep {item!r}: expected SECTION.KEY=V1,V2,... (TOML values), e.g. "
                           "task.time_scale=1.0,1.5")
    try:
        whole = apply_overrides({}, [f"{key}=[{values}]"], "--sweep")[parts[0]][parts[1]]
    except ProblemError:
        whole = None
    if isinstance(whole, list) and whole:
        return key, whole
    return key, [apply_overrides({}, [f"{key}={v}"], "--sweep")[parts[0]][parts[1]] for v in values.split(",")]


def job_problem_dict(template: Mapping, job: Mapping) -> dict:
    """The problem dict of ``job``: the template, its ``[demo]`` replaced, the swept keys set."""
    data = copy.deepcopy(dict(template))
    if job.get("demo") is not None:
        data["demo"] = copy.deepcopy(dict(job["demo"]))
    for key, value in (job.get("set") or {}).items():
        parts = key.split(".")
        if len(parts) != 2 or not all(parts):
            raise InvalidParameterError(f"job {job.get('id')}: set key {key!r} must be SECTION.KEY, e.g. task.dt")
        sec = data.setdefault(parts[0], {})
        if not isinstance(sec, dict):
            raise InvalidParameterError(f"job {job.get('id')}: {parts[0]} is not a section")
        sec[parts[1]] = copy.deepcopy(value)
    return data


def run_job(template: Mapping, job: Mapping, base_dir: str | None = None, figures_dir: str | None = None,
            source: str = "<template>") -> dict:
    """Run one job as ``cdmp solve`` would; return its row (plain, JSON-able data).

    Parameters
    ----------
    template : the problem dict; job : ``{"id", "demo", "set"}``
    base_dir : folder the template's relative paths are resolved against (default: the current one)
    figures_dir : when given, write the job's ``report.json`` and figures into ``figures_dir/<id>``
    source : name of the template in error messages

    Returns
    -------
    ``{"id", "demo", "set", "fit", "plan", "certificate", "seconds"}``, or ``{"id", "demo", "set",
    "error", "seconds"}`` when the job raises a :class:`cdmp.CdmpError`.
    """
    t0 = time.perf_counter()
    jid = job.get("id") or job_id(job)
    row: dict = {"id": jid, "demo": jsonable(job.get("demo")), "set": jsonable(job.get("set") or {})}
    try:
        problem = problem_from_dict(job_problem_dict(template, job), source=f"{source} [job {jid}]",
                                    base_dir=base_dir)
        out = None if figures_dir is None else os.path.join(figures_dir, jid)
        report = solve(problem, out, plots=figures_dir is not None)
        row.update(jsonable({k: report[k] for k in ("fit", "plan", "certificate")}))
    except CdmpError as e:
        row["error"] = one_line(e)
    row["seconds"] = time.perf_counter() - t0
    return row


# =========================================================================== results file
def read_results(path: str | os.PathLike) -> tuple[list[dict], int]:
    """The rows of a ``results.jsonl`` and the byte length of its complete lines.

    A last line without its newline (torn by a crash) is ignored; a complete line that is not JSON
    is an :class:`cdmp.OutputError`.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        return [], 0
    with open(path, "rb") as f:
        data = f.read()
    end = data.rfind(b"\n") + 1
    rows = []
    for n, line in enumerate(data[:end].splitlines(), 1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except ValueError as e:
            raise OutputError(f"{path}: line {n} is not JSON ({e}); move the file away to start over") from None
    return rows, end


class _Appender:
    """Appends rows to ``results.jsonl``: one ``os.write`` of a whole line on an ``O_APPEND`` fd, then fsync."""

    def __init__(self, path: str, keep_bytes: int):
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        if os.fstat(self.fd).st_size > keep_bytes:
            os.truncate(path, keep_bytes)    # drop a torn last line before appending to it

    def write(self, row: dict) -> None:
        line = (json.dumps(jsonable(row), allow_nan=False, separators=(",", ":")) + "\n").encode()
        n = os.write(self.fd, line)
        if n != len(line):
            raise OutputError(f"short write to the results file ({n} of {len(line)} bytes); disk full?")
        os.fsync(self.fd)

    def close(self) -> None:
        os.close(self.fd)


# =========================================================================== summary
def _get(row: Mapping, dotted: str) -> Any:
    v: Any = row
    for part in dotted.split("."):
        if not isinstance(v, Mapping):
            return None
        v = v.get(part)
    return v


def summarize(rows: Sequence[Mapping], jobs: int | None = None, skipped: int = 0) -> dict:
    """Counts (``jobs, done, failed, skipped``) and, per :data:`SUMMARY_METRICS`, ``median`` and ``worst``
    (largest) over the successful rows -- per :data:`OBSTACLE_METRICS` too when any row has them (worst
    clearance: the smallest) -- and ``certificate_holds`` (the share of them that holds)."""
    ok = [r for r in rows if "error" not in r]
    out: dict = {"jobs": len(rows) if jobs is None else jobs, "done": len(ok),
                 "failed": len(rows) - len(ok), "skipped": skipped, "metrics": {}}
    for key in SUMMARY_METRICS + OBSTACLE_METRICS:
        vals = [float(v) for v in (_get(r, key) for r in ok) if isinstance(v, (int, float))]
        if key in OBSTACLE_METRICS and not vals:
            continue
        worst = min if key == "plan.min_obstacle_distance" else max
        out["metrics"][key] = ({"median": statistics.median(vals), "worst": worst(vals), "n": len(vals)}
                               if vals else {"median": None, "worst": None, "n": 0})
    holds = [bool(_get(r, "certificate.holds")) for r in ok]
    out["certificate_holds"] = sum(holds) / len(holds) if holds else None
    return out


# =========================================================================== running
class _Progress:
    def __init__(self, total: int, callback: Callable[[str], None] | None):
        self.total, self.callback, self.t0, self.last = total, callback, time.perf_counter(), -1e9
        self.done = self.failed = 0

    def __call__(self, row: Mapping, final: bool = False) -> None:
        self.done += 1
        self.failed += "error" in row
        now = time.perf_counter()
        if self.callback and (final or self.done == self.total or now - self.last >= _PROGRESS_EVERY):
            self.last = now
            rate = self.done / max(now - self.t0, 1e-9)
            self.callback(f"{self.done}/{self.total} jobs run, {self.failed} failed, {rate:.2f} jobs/s")


def _failed_row(job: Mapping, exc: BaseException) -> dict:
    return {"id": job["id"], "demo": jsonable(job.get("demo")), "set": jsonable(job.get("set") or {}),
            "error": one_line(f"internal error: {type(exc).__name__}: {exc}")}


def _run_serial(runner: Runner, jobs: list[dict], args: tuple, emit: Callable[[dict], None]) -> None:
    for job in jobs:
        try:
            row = runner(*args[:1], job, *args[1:])
        except Exception as e:               # a bug in one job: a row, not a lost batch
            row = _failed_row(job, e)
        emit(row)


def _run_dask(client: Any, runner: Runner, jobs: list[dict], args: tuple, emit: Callable[[dict], None]) -> None:
    from distributed import as_completed  # lazily: `import cdmp` and the CLI never load Dask

    # the template travels inside every task (a few hundred bytes), not scattered: a scattered copy can be
    # lost with the workers holding it, and a hashed scatter key is shared (and released) between batches
    futures = {client.submit(runner, args[0], job, *args[1:], retries=RETRIES, pure=False): job for job in jobs}
    for fut in as_completed(futures):
        try:
            row = fut.result()
        except Exception as e:               # retries exhausted, or the worker died too often (KilledWorker)
            row = _failed_row(futures[fut], e)
        fut.release()
        emit(row)


def _prepare(jobs: Iterable[Mapping]) -> list[dict]:
    out, seen = [], set()
    for job in jobs:
        job = {**dict(job), "set": dict(job.get("set") or {})}
        job["id"] = str(job.get("id") or job_id(job))
        if job["id"] in seen:
            raise InvalidParameterError(f"two jobs have the id {job['id']!r}; give each job its own id")
        seen.add(job["id"])
        out.append(job)
    return out


def run(template: Mapping, jobs: Iterable[Mapping], client: Any = None, out_dir: str | os.PathLike | None = None,
        resume: bool = False, figures: bool = False, progress: Callable[[str], None] | None = None, *,
        base_dir: str | None = None, source: str = "<template>", runner: Runner | None = None) -> list[dict]:
    """Run every job (see the module docstring); return one row per job, in the order of ``jobs``.

    Parameters
    ----------
    template : problem dict; jobs : ``{"demo": {...}, "set": {...}, "id": ...}`` dicts
    client : a ``distributed.Client`` (jobs are submitted with ``retries``; a job on a worker that dies
        is rerun by the scheduler), or None: serially in this process
    out_dir : folder for ``results.jsonl`` (appended as rows complete) and ``summary.json``
    resume : skip the jobs whose ``id`` is already in ``out_dir/results.jsonl`` (their rows are returned)
    figures : also write each job's ``report.json`` and figures into ``out_dir/jobs/<id>``
    progress : callable taking one-line progress messages
    base_dir : folder the template's relative paths are resolved against; source : its name in errors
    runner : the job function (default :func:`run_job`; same signature, importable on the workers)

    Raises
    ------
    OutputError : ``results.jsonl`` exists and ``resume`` is false, or cannot be written.
    """
    jobs = _prepare(jobs)
    runner = runner or run_job
    if figures and out_dir is None:
        raise InvalidParameterError("figures=True needs an out_dir to write them into")
    args = (dict(template), base_dir, None if not figures else os.path.join(os.fspath(out_dir), "jobs"), source)
    rows: dict[str, dict] = {}
    appender, keep = None, 0
    if out_dir is not None:
        out_dir = os.fspath(out_dir)
        os.makedirs(out_dir, exist_ok=True)
        path = os.path.join(out_dir, RESULTS_FILE)
        if os.path.exists(path) and not resume:
            raise OutputError(f"{path}: exists; resume it (--resume / resume=True) or choose another folder")
        old, keep = read_results(path)
        wanted = {j["id"] for j in jobs}
        rows = {r["id"]: r for r in old if r.get("id") in wanted}
        appender = _Appender(path, keep)
    todo = [j for j in jobs if j["id"] not in rows]
    tick = _Progress(len(todo), progress)

    def emit(row: dict) -> None:
        rows[row["id"]] = row
        if appender is not None:
            appender.write(row)
        tick(row)

    try:
        if client is None:
            _run_serial(runner, todo, args, emit)
        else:
            _run_dask(client, runner, todo, args, emit)
    finally:
        if appender is not None:
            appender.close()
    out = [rows[j["id"]] for j in jobs]
    if out_dir is not None:
        atomic_write_json(os.path.join(out_dir, SUMMARY_FILE),
                          jsonable(summarize(out, len(jobs), skipped=len(jobs) - len(todo))))
    return out


#: Dask settings of the workers :func:`local_client` starts: the statistical profiler of every worker
#: (a stack sample each 10 ms) is off. On two busy cores it cost 9 % of the throughput of 2 workers on
#: fit+plan+certify jobs (benchmarks/bench_batch.py: 1.60x -> 1.76x the serial loop). Workers of an
#: existing scheduler keep their own settings (``DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False``).
WORKER_CONFIG = {"distributed.worker.profile.enabled": False}


@contextlib.contextmanager
def local_client(workers: int | None = None, scheduler: str | None = None) -> Iterator[Any]:
    """A ``distributed.Client`` (context manager): on ``scheduler`` (an address), or on a new
    ``LocalCluster`` of ``workers`` single-threaded processes (default: ``os.cpu_count()``, with
    :data:`WORKER_CONFIG`), closed on exit."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        with Client(scheduler) as client:
            yield client
        return
    with dask.config.set(WORKER_CONFIG):      # the nannies hand this configuration to their workers
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                               dashboard_address=None)
    with cluster, Client(cluster) as client:
        yield client

"""Problem files with several demonstrations of one skill: ``[demo] indices = [...]`` or
``[demo] files = [...]``, ``[fit] align`` / ``max_misalignment``, ``[envelope] demonstrated``.

The validation steps and :class:`~cdmp.app.problem.Problem` methods of :mod:`cdmp.app.problem`
delegate here (duck-typed: this module does not import it). See ``docs/multi.md``.
"""

from __future__ import annotations

from collections.abc import Callable

from ..demonstration import Demonstration
from ..errors import CdmpError, ProblemError
from ..limits import Envelope

__all__ = ["is_multi", "check_demo_table", "check_fit_and_robot", "read_demonstrations", "mean_demonstration_of",
           "envelope_fields", "MULTI_FIT_KEYS"]

#: ``[fit]`` keys of a fit to several demonstrations only.
MULTI_FIT_KEYS = ("align", "max_misalignment")


def is_multi(demo: dict) -> bool:
    """Whether a ``[demo]`` table names several demonstrations (``indices`` or ``files``)."""
    return "indices" in demo or "files" in demo


def check_demo_table(demo: dict, src: str, err: Callable[[str, str], ProblemError],
                     check_file: Callable[[dict, str], None]) -> bool:
    """The multi-demonstration rules of ``[demo]`` (source ``src``); True when ``files`` was checked
    completely (``check_file(table, field)`` checks one file)."""
    if "indices" in demo:
        if "index" in demo:
            raise err("demo.indices", "give demo.index (one demonstration) or demo.indices (several), not both")
        if src not in ("file", "lasa"):
            raise err("demo.indices", f"only for demo.file (.npy) and demo.lasa, not for demo.{src}")
    if src != "files":
        return False
    for k in ("index", "indices"):
        if k in demo:
            raise err(f"demo.{k}", "not with demo.files (each file is one demonstration; use "
                      "demo.file with demo.indices for several demonstrations of one .npy file)")
    for f in demo["files"]:
        check_file({**demo, "file": f}, "demo.files")
    return True


def check_fit_and_robot(demo: dict, fit: dict, robot: dict | None, err: Callable[[str, str], ProblemError],
                        sequence=()) -> None:
    """``[fit] align`` / ``max_misalignment`` need several demonstrations; ``[robot]`` takes one.

    With ``[[sequence]]`` tables (``sequence``, validated): the ``[fit]`` keys need one segment
    with several demonstrations (they apply to those segments), and ``[robot]`` is allowed (a
    sequence's demonstrations are used as given, in the robot's base frame: nothing is placed)."""
    multi = any(is_multi(s["demo"]) for s in sequence) if sequence else is_multi(demo)
    for k in MULTI_FIT_KEYS:
        if k in fit and not multi:
            what = "sequence[i].demo" if sequence else "demo"
            raise err(f"fit.{k}", f"only for several demonstrations ({what}.indices or {what}.files)")
    if multi and robot is not None and not sequence:
        raise err("robot", "not supported with several demonstrations (demo.indices / demo.files) yet; "
                  "use one demonstration (demo.index) with [robot]")


def read_demonstrations(problem, read: Callable[[dict, dict], Demonstration]) -> list[Demonstration]:
    """The demonstrations of ``problem.demo`` (``read(table, kw)`` reads one source table)."""
    d = problem.demo
    kw = {} if "window" not in d else {"window": d["window"]}
    key = "files" if "files" in d else ("file" if "file" in d else "lasa")
    try:
        if "files" in d:
            return [read({**d, "file": f}, kw) for f in d["files"]]
        return [read({**d, "index": i}, kw) for i in d["indices"]]
    except CdmpError as e:
        raise problem.error(f"demo.{key}", str(e)) from e


def mean_demonstration_of(problem, demos: list[Demonstration]) -> Demonstration:
    """The mean of ``demos`` on the fit's common timeline (the fitted model's nominal task)."""
    from ..fitting.align import align_demonstrations
    from ..fitting.multi import check_demonstrations, mean_demonstration
    try:
        return mean_demonstration(align_demonstrations(check_demonstrations(demos),
                                                       problem.fit.get("align", "dtw")).demos)
    except CdmpError as e:
        raise problem.error("demo", str(e)) from e


def envelope_fields(envelope: dict, demos: Callable[[], list[Demonstration]]) -> dict:
    """Keyword arguments of :class:`cdmp.Envelope` of an ``[envelope]`` table: with
    ``demonstrated = true`` those of :meth:`cdmp.Envelope.from_demonstrations`, overridden by the
    keys given."""
    env = {k: v for k, v in envelope.items() if k != "demonstrated"}
    if not envelope.get("demonstrated"):
        return env
    spanned = Envelope.from_demonstrations(demos())
    return {"start_box": spanned.start_box, "goal_box": spanned.goal_box,
            "goal_rotation": spanned.goal_rotation, "time_scale": spanned.time_scale, **env}

"""Problem files: a whole fit -> plan -> certify task in one TOML file (DESIGN §4).

A problem names where the demonstration comes from (``[demo]``), the DMP parameters (``[dmp]``),
the fitting method (``[fit]``), the safety limits (``[limits]``), the task (``[task]``: start, goal,
moving goal, time scale, duration, dt), an optional task envelope (``[envelope]``), options of the
certificate (``[certify]``: ``effort``, see :func:`cdmp.certify`) and optionally a robot
(``[robot]``). Every field is documented in ``problems/README.md`` (``[certify]``: in
``docs/cli.md``); the validators are :data:`cdmp.app.schema.SCHEMA`.

:func:`load_problem` parses a file with :mod:`tomllib`; :func:`problem_from_dict` validates a dict of
the same layout (the built-in problems of :mod:`cdmp.app.builtin` are such dicts). Validation is strict:

- an unknown section or key is an error naming it and the nearest valid one (:mod:`difflib`);
- every value is checked (type, shape, range, unit quaternions) with a one-line message that names
  the field, e.g. ``paper.toml: task.dt: must be > 0 s, got -0.001``;
- paths are relative to the problem file's folder and must exist.

All errors are :class:`cdmp.errors.ProblemError`.
"""

from __future__ import annotations

import copy
import difflib
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..demonstration import Demonstration
from ..errors import CdmpError, ProblemError, one_line
from ..io import DATA_VARIABLE, MiB, data_dir, read_text
from ..limits import Envelope, Limits
from ..model.primitive import CompositeDMP
from . import builtin, multi_demo
from .obstacle_tables import check_obstacles, make_shapes, obstacles_override
from .schema import MAX_STEPS, ORIENTATION_TASK_FIELDS, QUATERNION_TOLERANCE, SCHEMA, FieldError

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["Problem", "load_problem", "read_problem_data", "apply_overrides", "problem_from_dict",
           "builtin_problem", "resolve_path", "no_progress", "parse_toml", "SCHEMA", "MAX_PROBLEM_BYTES",
           "QUATERNION_TOLERANCE"]

#: Problem files larger than this are rejected (they are a few hundred bytes normally).
MAX_PROBLEM_BYTES = MiB
#: The sources of ``[demo]``: exactly one is given.
DEMO_SOURCES = ("file", "files", "builtin", "lasa")


def _nearest(key: str, valid: Iterable[str]) -> str:
    valid = list(valid)
    near = difflib.get_close_matches(key, valid, n=1, cutoff=0.5)
    if near:
        return f"; did you mean {near[0]!r}?"
    return f"; valid: {', '.join(sorted(valid))}"


def no_progress(_msg: str) -> None:
    """The default progress callback of the stages: says nothing."""


# =========================================================================== the problem
@dataclass
class Problem:
    """A validated problem. Sections are plain dicts of validated values (NumPy arrays for vectors).

    Attributes
    ----------
    name : str
    source : str, the file it came from (or ``builtin:NAME``)
    base_dir : str, folder that relative paths are resolved against
    demo, dmp, fit, limits, task, envelope, certify, robot : dict
        The sections as validated; absent keys are absent (defaults are applied where used).
    """

    name: str
    source: str
    base_dir: str
    demo: dict
    dmp: dict = field(default_factory=dict)
    fit: dict = field(default_factory=dict)
    limits: dict = field(default_factory=dict)
    task: dict = field(default_factory=dict)
    envelope: dict | None = None
    robot: dict | None = None
    description: str = ""
    certify: dict = field(default_factory=dict)
    #: ``[[obstacles]]`` tables as validated (:mod:`cdmp.app.obstacle_tables`), in file order
    obstacles: list = field(default_factory=list)
    #: ``[[sequence]]`` tables as validated (:mod:`cdmp.app.sequence_stage`; ``demo`` is then the first's)
    sequence: list = field(default_factory=list)

    # ------------------------------------------------------------------ errors
    def error(self, field_name: str, message: str) -> ProblemError:
        """A :class:`ProblemError` ``"<source>: <field>: <message>"`` (one line)."""
        return ProblemError(one_line(f"{self.source}: {field_name}: {message}"))

    # ------------------------------------------------------------------ derived objects
    @property
    def multi_demo(self) -> bool:
        """Whether ``[demo]`` names several demonstrations (``indices`` or ``files``)."""
        return multi_demo.is_multi(self.demo)

    def load_demonstrations(self) -> list[Demonstration]:
        """Every demonstration of ``[demo]``: those of ``indices`` or ``files``, or the one."""
        if not self.multi_demo:
            return [self.load_demonstration()]
        return multi_demo.read_demonstrations(self, self._read_demonstration)

    def load_demonstration(self) -> Demonstration:
        """The demonstration of ``[demo]`` (errors name the ``demo.*`` field); with several
        (``indices``, ``files``) their mean on the fit's common timeline, whose start, goal and
        duration are the fitted model's nominal task (:mod:`cdmp.app.multi_demo`)."""
        d = self.demo
        if self.multi_demo:
            return multi_demo.mean_demonstration_of(self, self.load_demonstrations())
        key = next((k for k in DEMO_SOURCES if k in d), "file")
        try:
            return self._read_demonstration(d, {} if "window" not in d else {"window": d["window"]})
        except CdmpError as e:
            raise self.error(f"demo.{key}", str(e)) from e

    def _read_demonstration(self, d: dict, kw: dict) -> Demonstration:
        if "builtin" in d:
            demo = builtin.demonstration(d["builtin"])
            return demo if not kw else Demonstration(demo.t, demo.position, demo.orientation, **kw)
        if "lasa" in d:
            return Demonstration.from_lasa(d["lasa"], index=d.get("index", 0), **kw)
        path = self.path(d["file"])
        ext = os.path.splitext(path)[1].lower()
        if ext == ".csv":
            return Demonstration.from_csv(path, position_scale=d.get("position_scale", 1.0), **kw)
        if ext == ".npz":
            return Demonstration.from_npz(path, position_scale=d.get("position_scale", 1.0), **kw)
        return Demonstration.from_robotasks(path, index=d.get("index", 0),
                                            position_scale=d.get("position_scale", 0.01),
                                            duration=d.get("duration", 10.0), **kw)

    def path(self, rel: str) -> str:
        """``rel`` resolved as :func:`resolve_path` does."""
        return resolve_path(self.base_dir, rel)

    def dmp_params(self) -> dict:
        """Keyword arguments of :func:`cdmp.fit` from ``[dmp]``."""
        return dict(self.dmp)

    def fit_options(self) -> dict:
        """``method`` and its options from ``[fit]`` (default method ``"lstsq"``)."""
        out = {"method": "lstsq"}
        out.update(self.fit)
        return out

    def make_limits(self) -> Limits:
        """:class:`cdmp.Limits` of ``[limits]`` (no section: no bound)."""
        return Limits(**self.limits)

    def make_envelope(self) -> Envelope | None:
        """:class:`cdmp.Envelope` of ``[envelope]``, or None.

        ``demonstrated = true``: :meth:`cdmp.Envelope.from_demonstrations` of the demonstrations
        of ``[demo]``; the other keys given override its fields."""
        if self.envelope is None:
            return None
        return Envelope(**multi_demo.envelope_fields(self.envelope, self.load_demonstrations))

    def make_obstacles(self) -> list:
        """The shapes of ``[[obstacles]]`` (:class:`cdmp.Sphere`, ``Capsule``, ``Box``, ``HalfSpace``; [] if none)."""
        return make_shapes(self.obstacles)

    def certify_options(self) -> dict:
        """Keyword arguments of :func:`cdmp.certify` from ``[certify]`` (``effort``; none when absent)."""
        return dict(self.certify)

    def rollout_kwargs(self, model: CompositeDMP) -> dict:
        """Keyword arguments of :meth:`cdmp.CompositeDMP.rollout` from ``[task]``.

        Checks the orientation fields against the model (position-only models take none).
        """
        kw = {k: v for k, v in self.task.items() if k != "filter"}
        if not model.has_orientation:
            for k in ORIENTATION_TASK_FIELDS:
                if k in kw:
                    raise self.error(f"task.{k}", "given, but the demonstration has no orientation; "
                                     "remove it or use a demonstration with orientation")
        return kw

    def check_steps(self, tau_d: float) -> None:
        """Reject a ``duration / dt`` of fewer than one step or of too many samples."""
        t = self.task
        dt = t.get("dt", 0.001)
        dur = t.get("duration", t.get("time_scale", 1.0) * tau_d + t.get("goal_motion_duration", 0.0))
        n = dur / dt
        if round(n) < 1:
            raise self.error("task.duration", f"{dur:g} s is shorter than one step (dt = {dt:g} s); "
                             "give a duration of at least dt")
        if n > MAX_STEPS:
            raise self.error("task.dt", f"duration/dt = {n:.3g} samples exceed {MAX_STEPS}; raise dt "
                             "or shorten task.duration")

    def to_dict(self) -> dict:
        """The validated problem as plain JSON-able data (for reports)."""
        def plain(v):
            if isinstance(v, np.ndarray):
                return v.tolist()
            if isinstance(v, tuple):
                return [plain(x) for x in v]
            if isinstance(v, dict):
                return {k: plain(x) for k, x in v.items()}
            return v
        out = {"name": self.name, "source": self.source}
        for k in ("demo", "dmp", "fit", "limits", "task", "envelope", "robot"):
            v = getattr(self, k)
            if v is not None:
                out[k] = plain(v)
        if self.certify:
            out["certify"] = plain(self.certify)
        for k in ("obstacles", "sequence"):
            if getattr(self, k):
                out[k] = [plain(t) for t in getattr(self, k)]
        return out


# =========================================================================== validation steps
def resolve_path(base_dir: str, rel: str) -> str:
    """``rel`` resolved against ``base_dir`` (the problem file's folder); ``${CDMP_DATA}`` (or
    ``$CDMP_DATA``) stands for the shared data folder (:func:`cdmp.io.data_dir`)."""
    for token in ("${" + DATA_VARIABLE + "}", "$" + DATA_VARIABLE):
        if token in rel:
            try:
                rel = rel.replace(token, str(data_dir()))
            except CdmpError as e:
                raise ProblemError(str(e)) from None
    return os.path.normpath(os.path.join(base_dir, os.path.expanduser(rel)))


class _Checker:
    """Builds the one-line errors ``"<source>: <field>: <message>"`` of one problem."""

    def __init__(self, source: str):
        self.source = source

    def __call__(self, fld: str, msg: str) -> ProblemError:
        return ProblemError(one_line(f"{self.source}: {fld}: {msg}"))

    def value(self, fld: str, validator, v):
        try:
            return validator(v)
        except FieldError as e:
            raise self(fld, str(e)) from None


def _validate_fields(data: dict, err: _Checker) -> dict:
    """Every section and key against :data:`SCHEMA`: ``{section: {key: value}}`` (``""``: top level)."""
    if not isinstance(data, dict):
        raise ProblemError(f"{err.source}: a problem must be a table of sections, got {type(data).__name__}")
    sections = {k: v for k, v in data.items() if isinstance(v, dict)}
    top = {k: v for k, v in data.items() if not isinstance(v, dict)}
    for k in sections:
        if k not in SCHEMA or k == "":
            raise err(f"[{k}]", f"unknown section{_nearest(k, [s for s in SCHEMA if s])}")
    out = {"": {}}
    for k, v in top.items():
        if k in SCHEMA:
            raise err(k, f"must be a section [{k}] (a table), got {v!r}")
        if k not in SCHEMA[""]:
            raise err(k, f"unknown key{_nearest(k, list(SCHEMA['']) + [s for s in SCHEMA if s])}")
        out[""][k] = err.value(k, SCHEMA[""][k], v)
    for sec, table in sections.items():
        spec = SCHEMA[sec]
        vals = {}
        for k, v in table.items():
            if k not in spec:
                raise err(f"{sec}.{k}", f"unknown key{_nearest(k, spec)}")
            if isinstance(v, dict):
                raise err(f"{sec}.{k}", f"must be a value, not a table, got {v!r}")
            vals[k] = err.value(f"{sec}.{k}", spec[k], v)
        out[sec] = vals
    return out


def _check_demo(demo: dict | None, base_dir: str, err: _Checker) -> dict:
    """``[demo]``: exactly one source; a file that exists and fits the other keys."""
    if demo is None:
        raise err("[demo]", "missing; give demo.file, demo.builtin or demo.lasa "
                  "(e.g. [demo] builtin = \"paper_fig7\")")
    srcs = [k for k in DEMO_SOURCES if k in demo]
    if len(srcs) != 1:
        what = "none" if not srcs else " and ".join(f"demo.{s}" for s in srcs)
        raise err("demo", f"give exactly one of demo.file, demo.files, demo.builtin, demo.lasa (got {what})")
    src = srcs[0]
    if multi_demo.check_demo_table(demo, src, err, lambda d, f: _check_demo_file(d, base_dir, err, f)):
        return demo
    if src == "file":
        _check_demo_file(demo, base_dir, err)
        return demo
    for k in ("position_scale", "duration") + (("index",) if src == "builtin" else ()):
        if k in demo:
            raise err(f"demo.{k}", f"only for demo.file{' and demo.lasa' if k == 'index' else ''}, "
                      f"not for demo.{src}")
    if src == "builtin" and demo["builtin"] not in builtin.DEMONSTRATIONS:
        raise err("demo.builtin", f"unknown built-in demonstration {demo['builtin']!r}"
                  f"{_nearest(demo['builtin'], builtin.DEMONSTRATIONS)}")
    return demo


def _check_demo_file(demo: dict, base_dir: str, err: _Checker, fld: str = "demo.file") -> None:
    path = resolve_path(base_dir, demo["file"])
    if not os.path.isfile(path):
        raise err(fld, f"no such file {path} (paths are relative to the problem file's folder)")
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".csv", ".npz", ".npy"):
        raise err(fld, f"unsupported file type {ext!r}; use .csv, .npz or .npy")
    if "indices" in demo and ext != ".npy":
        raise err("demo.indices", f"only for .npy files (several demonstrations in one file), not {ext}; "
                  "give several files with demo.files")
    if "duration" in demo and ext != ".npy":
        raise err("demo.duration", f"only for .npy files (without a time column); {ext} files "
                  "carry their own time")
    if "index" in demo and ext == ".csv":
        raise err("demo.index", ".csv files hold one demonstration; remove demo.index")


def _check_task(task: dict, err: _Checker) -> dict:
    """``[task]`` fields that depend on each other."""
    if "goal_motion_duration" in task and not ("goal_velocity" in task or "goal_angular_velocity" in task):
        raise err("task.goal_motion_duration", "given without task.goal_velocity or "
                  "task.goal_angular_velocity; the goal does not move")
    if "duration" in task and "dt" in task and task["dt"] >= task["duration"]:
        raise err("task.dt", f"must be smaller than task.duration ({task['duration']} s), got {task['dt']}")
    if "dt" in task and "duration" in task and task["duration"] / task["dt"] > MAX_STEPS:
        raise err("task.dt", f"duration/dt = {task['duration'] / task['dt']:.3g} samples exceed "
                  f"{MAX_STEPS}; raise dt or shorten task.duration")
    return task


def _check_robot(robot: dict | None, base_dir: str, err: _Checker) -> dict | None:
    """``[robot]``: exactly one of ``name`` and ``urdf``; the URDF exists."""
    if robot is None:
        return None
    if ("name" in robot) == ("urdf" in robot):
        raise err("robot", "give exactly one of robot.name or robot.urdf")
    if "urdf" in robot:
        path = resolve_path(base_dir, robot["urdf"])
        if not os.path.isfile(path):
            raise err("robot.urdf", f"no such file {path}")
    return robot


def problem_from_dict(data: dict, source: str = "<problem>", base_dir: str | None = None) -> Problem:
    """Validate a dict in the problem-file layout; see the module docstring.

    Parameters
    ----------
    data : dict with the sections of a problem file
    source : name used in error messages (the file name)
    base_dir : folder relative paths are resolved against (default: the current folder)

    Raises
    ------
    ProblemError naming the field.
    """
    err = _Checker(source)
    obstacles, sequence = [], []
    if isinstance(data, dict) and "sequence" in data:     # [[sequence]]: cdmp.app.sequence_stage
        from .sequence_stage import check_sequence
        data, sequence = check_sequence(data, source, base_dir)
    if isinstance(data, dict):                            # [[obstacles]]: an array of tables
        data = dict(data)
        obstacles = check_obstacles(data.pop("obstacles", None), source, data)
    out = _validate_fields(data, err)
    base_dir = os.path.abspath(base_dir or os.getcwd())
    demo = _check_demo(out.get("demo"), base_dir, err)
    task = _check_task(out.get("task", {}), err)
    robot = _check_robot(out.get("robot"), base_dir, err)
    multi_demo.check_fit_and_robot(demo, out.get("fit", {}), robot, err, sequence)
    top = out[""]
    name = top.get("name") or (os.path.splitext(os.path.basename(source))[0] if source else "problem")
    return Problem(name=name, source=source, base_dir=base_dir, demo=demo, dmp=out.get("dmp", {}),
                   fit=out.get("fit", {}), limits=out.get("limits", {}), task=task,
                   envelope=out.get("envelope"), robot=robot, description=top.get("description", ""),
                   certify=out.get("certify", {}), obstacles=obstacles, sequence=sequence)


# =========================================================================== reading
def read_problem_data(path: str | os.PathLike) -> dict:
    """The raw table of a problem file (TOML), not yet validated; errors are ProblemError.

    The file is read with :func:`cdmp.io.read_text`, at most :data:`MAX_PROBLEM_BYTES`.
    """
    path = os.fspath(path)
    if not os.path.lexists(path):
        raise ProblemError(f"{path}: no such problem file")
    try:
        text = read_text(path, MAX_PROBLEM_BYTES, "problem file", ProblemError)
    except ProblemError as e:
        raise ProblemError(one_line(str(e))) from None
    return parse_toml(text, path)


#: Deepest nesting of tables and arrays a problem file may have (the schema needs 3: a box).
MAX_TOML_DEPTH = 8


class TomlSyntaxError(ProblemError):
    """The text is not TOML (as opposed to TOML that is too deep or holds an unreadable value)."""


def parse_toml(text: str, source: str) -> dict:
    """``text`` parsed as TOML, nested at most :data:`MAX_TOML_DEPTH` deep; ProblemError otherwise
    (:class:`TomlSyntaxError` for text that is not TOML; also for integers too long to convert and
    nesting too deep for the parser itself)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise TomlSyntaxError(one_line(f"{source}: not valid TOML: {e}")) from None
    except RecursionError:
        raise ProblemError(f"{source}: tables or arrays nested too deeply (at most {MAX_TOML_DEPTH})") from None
    except ValueError as e:                  # e.g. an integer of more than 4300 digits
        raise ProblemError(one_line(f"{source}: a value cannot be read: {e}")) from None
    if _depth(data) > MAX_TOML_DEPTH:
        raise ProblemError(f"{source}: tables or arrays nested too deeply (at most {MAX_TOML_DEPTH})")
    return data


def _depth(v: Any) -> int:
    """Nesting depth of tables and arrays, iteratively (no recursion limit to hit)."""
    deepest, stack = 0, [(v, 0)]
    while stack:
        x, d = stack.pop()
        deepest = max(deepest, d)
        if isinstance(x, dict):
            stack.extend((y, d + 1) for y in x.values())
        elif isinstance(x, list):
            stack.extend((y, d + 1) for y in x)
    return deepest


def apply_overrides(data: dict, overrides: Sequence[str] | None, source: str = "<problem>") -> dict:
    """Set ``SECTION.KEY = VALUE`` overrides (strings; VALUE in TOML syntax) on a problem table.

    ``"task.dt=0.005"``, ``"fit.method=\"gd\""`` (or unquoted ``fit.method=gd``),
    ``"task.goal_position=[0.5, 0, 0.2]"``. The ``[[obstacles]]`` list is replaced as a whole:
    ``'obstacles=[{shape = "sphere", center = [0.4, 0, 0.3], radius = 0.03}]'`` (``obstacles=[]``:
    none); one key of one table cannot be set. Returns a new dict; validation happens later.
    """
    data = copy.deepcopy(data)
    for item in overrides or ():
        if "=" not in item:
            raise ProblemError(f"--set {item!r}: expected SECTION.KEY=VALUE, e.g. task.dt=0.005")
        key, value = (s.strip() for s in item.split("=", 1))
        if key.split(".")[0].split("[")[0] == "obstacles":      # the whole [[obstacles]] list
            data["obstacles"] = obstacles_override(item, key, _override_value(value))
            continue
        parts = key.split(".")
        if len(parts) != 2 or not all(parts):
            raise ProblemError(f"--set {item!r}: the key must be SECTION.KEY, e.g. task.dt")
        v = _override_value(value, key)
        sec = data.setdefault(parts[0], {})
        if not isinstance(sec, dict):
            raise ProblemError(f"{source}: {parts[0]}: is not a section")
        sec[parts[1]] = v
    return data


def _override_value(value: str, key: str = "obstacles"):
    """An override's VALUE parsed as TOML; a bare word is a string (too deep or unreadable values raise)."""
    try:
        return parse_toml(f"v = {value}", f"--set {key}")["v"]
    except TomlSyntaxError:
        return value


def load_problem(path: str | os.PathLike, overrides: Sequence[str] | None = None) -> Problem:
    """Read and validate a problem file (TOML), after applying ``overrides`` (see
    :func:`apply_overrides`).

    Raises
    ------
    ProblemError
        The file is missing, unreadable, too large, not TOML, or a field is invalid; the one-line
        message names the file and the field.
    """
    path = os.fspath(path)
    data = apply_overrides(read_problem_data(path), overrides, path)
    return problem_from_dict(data, source=path, base_dir=os.path.dirname(os.path.abspath(path)))


def builtin_problem(name: str | None = None, overrides: Sequence[str] | None = None) -> Problem:
    """A built-in problem of :mod:`cdmp.app.builtin` (default: the paper's Fig. 7 case)."""
    name = name or builtin.DEFAULT_PROBLEM
    src = f"builtin:{name}"
    return problem_from_dict(apply_overrides(builtin.problem_dict(name), overrides, src), source=src)

"""Problem files: a whole fit -> plan -> certify task in one TOML file (DESIGN §4).

A problem names where the demonstration comes from (``[demo]``), the DMP parameters (``[dmp]``),
the fitting method (``[fit]``), the safety limits (``[limits]``), the task (``[task]``: start, goal,
moving goal, time scale, duration, dt), an optional task envelope (``[envelope]``) and optionally a
robot (``[robot]``). Every field is documented in ``problems/README.md``.

:func:`load_problem` parses a file with :mod:`tomllib`; :func:`problem_from_dict` validates a dict of
the same layout (the built-in problems of :mod:`cdmp.builtin` are such dicts). Validation is strict:

- an unknown section or key is an error naming it and the nearest valid one (:mod:`difflib`);
- every value is checked (type, shape, range, unit quaternions) with a one-line message that names
  the field, e.g. ``paper.toml: task.dt: must be > 0 s, got -0.001``;
- paths are relative to the problem file's folder and must exist.

All errors are :class:`cdmp.errors.ProblemError`.
"""

from __future__ import annotations

import difflib
import math
import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import CdmpError, ProblemError
from ..io import DATA_VARIABLE, data_dir

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["Problem", "load_problem", "read_problem_data", "apply_overrides", "problem_from_dict",
           "builtin_problem", "SCHEMA",
           "MAX_PROBLEM_BYTES", "QUATERNION_TOLERANCE"]

#: Problem files larger than this are rejected (they are a few hundred bytes normally).
MAX_PROBLEM_BYTES = 1 << 20
#: Quaternions in a problem file whose norm is within this of 1 are normalised; others are an error.
QUATERNION_TOLERANCE = 1e-2
#: Fitting methods and safety-filter modes accepted in a problem file.
FIT_METHODS = ("lstsq", "gd", "nlp")
FILTERS = ("qp", "temporal", "none")


# =========================================================================== field validators
class _Bad(Exception):
    """Internal: a value is wrong; the message is completed with the field name."""


def _number(v, *, positive=False, nonneg=False, integer=False, lo=None, hi=None, unit=""):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _Bad(f"must be {'an integer' if integer else 'a number'}, got {v!r}")
    if integer and not isinstance(v, int):
        raise _Bad(f"must be an integer, got {v!r}")
    if not math.isfinite(v):
        raise _Bad(f"must be finite, got {v!r}")
    u = f" {unit}" if unit else ""
    if positive and not v > 0:
        raise _Bad(f"must be > 0{u}, got {v!r}")
    if nonneg and v < 0:
        raise _Bad(f"must be >= 0{u}, got {v!r}")
    if lo is not None and v < lo:
        raise _Bad(f"must be >= {lo}{u}, got {v!r}")
    if hi is not None and v > hi:
        raise _Bad(f"must be <= {hi}{u}, got {v!r}")
    return int(v) if integer else float(v)


def num(**kw):
    return lambda v: _number(v, **kw)


def integer(**kw):
    return lambda v: _number(v, integer=True, **kw)


def boolean(v):
    if not isinstance(v, bool):
        raise _Bad(f"must be true or false, got {v!r}")
    return v


def string(v):
    if not isinstance(v, str) or not v.strip():
        raise _Bad(f"must be a non-empty string, got {v!r}")
    return v


def choice(*options):
    def f(v):
        if v not in options:
            near = difflib.get_close_matches(str(v), options, n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise _Bad(f"must be one of {', '.join(repr(o) for o in options)}, got {v!r}{hint}")
        return v
    return f


def _vector(v, n, what="numbers"):
    if not isinstance(v, (list, tuple)):
        raise _Bad(f"must be a list of {n} {what}, got {v!r}")
    if len(v) != n:
        raise _Bad(f"must have {n} values, got {len(v)}")
    return np.array([_number(x) for x in v], dtype=float)


def vec3(v):
    return _vector(v, 3)


def quaternion(v):
    q = _vector(v, 4)
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > QUATERNION_TOLERANCE:
        raise _Bad(f"must be a unit quaternion [w, x, y, z] (norm 1 +- {QUATERNION_TOLERANCE}), "
                   f"its norm is {n:.6g}")
    return q / n


def box(v):
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise _Bad(f"must be [[lower x, y, z], [upper x, y, z]], got {v!r}")
    lo, hi = vec3(v[0]), vec3(v[1])
    if (hi < lo).any():
        raise _Bad(f"lower corner {lo.tolist()} exceeds upper corner {hi.tolist()}")
    return lo, hi


def time_scale_range(v):
    if isinstance(v, (list, tuple)):
        if len(v) != 2:
            raise _Bad(f"must be a number or [min, max], got {v!r}")
        a, b = (_number(x, positive=True) for x in v)
        if a > b:
            raise _Bad(f"[min, max] needs min <= max, got {v!r}")
        return (a, b)
    a = _number(v, positive=True)
    return (a, a)


#: section -> key -> validator. This is the complete list of valid fields (see problems/README.md).
SCHEMA = {
    "": {"name": string, "description": string},
    "demo": {"file": string, "builtin": string, "lasa": string, "index": integer(nonneg=True),
             "position_scale": num(positive=True), "duration": num(positive=True, unit="s"),
             "window": integer(lo=5)},
    "dmp": {"n_basis": integer(lo=2, hi=2000), "alpha_z": num(positive=True),
            "beta_z": num(positive=True), "alpha_x": num(positive=True), "gamma": num(positive=True),
            "rho": num(positive=True),
            "spatial_scaling": choice("diagonal", "rotation", "none"),
            "basis": choice("normalized", "plain"), "width_factor": num(positive=True),
            "tau_adaptation": boolean, "tau_min_ratio": num(positive=True),
            "orientation_target": choice("log", "omega"),
            "zero_displacement_tol": num(nonneg=True), "ridge": num(nonneg=True)},
    "fit": {"method": choice(*FIT_METHODS), "objective": choice("forcing", "trajectory"),
            "end_weight": num(nonneg=True),
            "epochs": integer(lo=1),
            "lr_position": num(positive=True), "lr_orientation": num(positive=True)},
    "limits": {"linear_velocity": num(positive=True, unit="m/s"),
               "angular_velocity": num(positive=True, unit="rad/s"),
               "linear_acceleration": num(positive=True, unit="m/s^2"),
               "angular_acceleration": num(positive=True, unit="rad/s^2")},
    "task": {"start_position": vec3, "start_orientation": quaternion, "goal_position": vec3,
             "goal_orientation": quaternion, "goal_velocity": vec3, "goal_angular_velocity": vec3,
             "goal_motion_duration": num(nonneg=True, unit="s"),
             "start_velocity": vec3, "start_angular_velocity": vec3,
             "time_scale": num(positive=True), "duration": num(positive=True, unit="s"),
             "dt": num(positive=True, hi=1.0, unit="s"), "filter": choice(*FILTERS)},
    "envelope": {"goal_box": box, "start_box": box, "goal_rotation": num(nonneg=True, hi=math.pi),
                 "time_scale": time_scale_range, "goal_speed": num(nonneg=True, unit="m/s")},
    "robot": {"name": string, "urdf": string, "frame": string, "place": choice("none", "start", "middle"),
              "tool_orientation": choice("keep", "home")},
}

#: Fields of ``[task]`` that only make sense with an orientation.
ORIENTATION_TASK_FIELDS = ("start_orientation", "goal_orientation", "goal_angular_velocity",
                           "start_angular_velocity")
#: Largest number of rollout samples a problem may ask for (duration / dt).
MAX_STEPS = 2_000_000


def _nearest(key, valid):
    near = difflib.get_close_matches(key, list(valid), n=1, cutoff=0.5)
    if near:
        return f"; did you mean {near[0]!r}?"
    return f"; valid: {', '.join(sorted(valid))}"


# =========================================================================== the problem
@dataclass
class Problem:
    """A validated problem. Sections are plain dicts of validated values (NumPy arrays for vectors).

    Attributes
    ----------
    name : str
    source : str, the file it came from (or ``builtin:NAME``)
    base_dir : str, folder that relative paths are resolved against
    demo, dmp, fit, limits, task, envelope, robot : dict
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

    # ------------------------------------------------------------------ errors
    def error(self, field_name: str, message: str) -> ProblemError:
        """A :class:`ProblemError` ``"<source>: <field>: <message>"`` (one line)."""
        return ProblemError(_one_line(f"{self.source}: {field_name}: {message}"))

    # ------------------------------------------------------------------ derived objects
    def load_demonstration(self):
        """The demonstration of ``[demo]`` (errors name the ``demo.*`` field)."""
        from ..demonstration import Demonstration
        d = self.demo
        kw = {} if "window" not in d else {"window": d["window"]}
        try:
            if "builtin" in d:
                from .builtin import demonstration
                demo = demonstration(d["builtin"])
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
        except CdmpError as e:
            key = "builtin" if "builtin" in d else "lasa" if "lasa" in d else "file"
            raise self.error(f"demo.{key}", str(e)) from e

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

    def make_limits(self):
        """:class:`cdmp.Limits` of ``[limits]`` (no section: no bound)."""
        from ..limits import Limits
        return Limits(**self.limits)

    def make_envelope(self):
        """:class:`cdmp.Envelope` of ``[envelope]``, or None."""
        if self.envelope is None:
            return None
        from ..limits import Envelope
        return Envelope(**self.envelope)

    def rollout_kwargs(self, model) -> dict:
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
        """Reject a ``duration / dt`` that would need too many samples."""
        t = self.task
        dt = t.get("dt", 0.001)
        dur = t.get("duration", t.get("time_scale", 1.0) * tau_d + t.get("goal_motion_duration", 0.0))
        n = dur / dt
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
        return out


def _one_line(s: str) -> str:
    return " ".join(str(s).split())


# =========================================================================== parsing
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
    def err(fld, msg):
        return ProblemError(_one_line(f"{source}: {fld}: {msg}"))

    if not isinstance(data, dict):
        raise ProblemError(f"{source}: a problem must be a table of sections, got {type(data).__name__}")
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
            raise err(k, f"unknown key{_nearest(k, list(SCHEMA[''] ) + [s for s in SCHEMA if s])}")
        try:
            out[""][k] = SCHEMA[""][k](v)
        except _Bad as e:
            raise err(k, str(e)) from None
    for sec, table in sections.items():
        spec = SCHEMA[sec]
        vals = {}
        for k, v in table.items():
            if k not in spec:
                raise err(f"{sec}.{k}", f"unknown key{_nearest(k, spec)}")
            if isinstance(v, dict):
                raise err(f"{sec}.{k}", f"must be a value, not a table, got {v!r}")
            try:
                vals[k] = spec[k](v)
            except _Bad as e:
                raise err(f"{sec}.{k}", str(e)) from None
        out[sec] = vals

    base_dir = os.path.abspath(base_dir or os.getcwd())
    # ---- [demo]: exactly one source
    if "demo" not in out:
        raise err("[demo]", "missing; give demo.file, demo.builtin or demo.lasa "
                  "(e.g. [demo] builtin = \"paper_fig7\")")
    demo = out["demo"]
    srcs = [k for k in ("file", "builtin", "lasa") if k in demo]
    if len(srcs) != 1:
        what = "none" if not srcs else " and ".join(f"demo.{s}" for s in srcs)
        raise err("demo", f"give exactly one of demo.file, demo.builtin, demo.lasa (got {what})")
    src = srcs[0]
    if src == "file":
        path = resolve_path(base_dir, demo["file"])
        if not os.path.isfile(path):
            raise err("demo.file", f"no such file {path} (paths are relative to the problem file's "
                      "folder)")
        ext = os.path.splitext(path)[1].lower()
        if ext not in (".csv", ".npz", ".npy"):
            raise err("demo.file", f"unsupported file type {ext!r}; use .csv, .npz or .npy")
        if "duration" in demo and ext != ".npy":
            raise err("demo.duration", f"only for .npy files (without a time column); {ext} files "
                      "carry their own time")
        if "index" in demo and ext == ".csv":
            raise err("demo.index", ".csv files hold one demonstration; remove demo.index")
    else:
        for k in ("position_scale", "duration") + (("index",) if src == "builtin" else ()):
            if k in demo:
                raise err(f"demo.{k}", f"only for demo.file{' and demo.lasa' if k == 'index' else ''}, "
                          f"not for demo.{src}")
        if src == "builtin":
            from .builtin import DEMONSTRATIONS
            if demo["builtin"] not in DEMONSTRATIONS:
                raise err("demo.builtin", f"unknown built-in demonstration {demo['builtin']!r}"
                          f"{_nearest(demo['builtin'], DEMONSTRATIONS)}")
    # ---- cross-field checks
    task = out.get("task", {})
    if "goal_motion_duration" in task and not ("goal_velocity" in task or "goal_angular_velocity" in task):
        raise err("task.goal_motion_duration", "given without task.goal_velocity or "
                  "task.goal_angular_velocity; the goal does not move")
    if "duration" in task and "dt" in task and task["dt"] >= task["duration"]:
        raise err("task.dt", f"must be smaller than task.duration ({task['duration']} s), got {task['dt']}")
    if "dt" in task and "duration" in task and task["duration"] / task["dt"] > MAX_STEPS:
        raise err("task.dt", f"duration/dt = {task['duration'] / task['dt']:.3g} samples exceed "
                  f"{MAX_STEPS}; raise dt or shorten task.duration")
    robot = out.get("robot")
    if robot is not None:
        if ("name" in robot) == ("urdf" in robot):
            raise err("robot", "give exactly one of robot.name or robot.urdf")
        if "urdf" in robot:
            path = os.path.normpath(os.path.join(base_dir, robot["urdf"]))
            if not os.path.isfile(path):
                raise err("robot.urdf", f"no such file {path}")
    top = out[""]
    name = top.get("name") or (os.path.splitext(os.path.basename(source))[0] if source else "problem")
    return Problem(name=name, source=source, base_dir=base_dir, demo=demo, dmp=out.get("dmp", {}),
                   fit=out.get("fit", {}), limits=out.get("limits", {}), task=task,
                   envelope=out.get("envelope"), robot=robot, description=top.get("description", ""))


def read_problem_data(path) -> dict:
    """The raw table of a problem file (TOML), not yet validated; errors are ProblemError."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_PROBLEM_BYTES + 1)
    except FileNotFoundError:
        raise ProblemError(f"{path}: no such problem file") from None
    except IsADirectoryError:
        raise ProblemError(f"{path}: is a folder, expected a problem file (.toml)") from None
    except OSError as e:
        raise ProblemError(_one_line(f"{path}: cannot read: {e}")) from None
    if len(raw) > MAX_PROBLEM_BYTES:
        raise ProblemError(f"{path}: larger than {MAX_PROBLEM_BYTES} bytes; not a problem file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ProblemError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ProblemError(_one_line(f"{path}: not valid TOML: {e}")) from None
    return data


def apply_overrides(data: dict, overrides, source="<problem>") -> dict:
    """Set ``SECTION.KEY = VALUE`` overrides (strings; VALUE in TOML syntax) on a problem table.

    ``"task.dt=0.005"``, ``"fit.method=\"gd\""`` (or unquoted ``fit.method=gd``),
    ``"task.goal_position=[0.5, 0, 0.2]"``. Returns a new dict; validation happens later.
    """
    import copy
    data = copy.deepcopy(data)
    for item in overrides or ():
        if "=" not in item:
            raise ProblemError(f"--set {item!r}: expected SECTION.KEY=VALUE, e.g. task.dt=0.005")
        key, value = (s.strip() for s in item.split("=", 1))
        parts = key.split(".")
        if len(parts) != 2 or not all(parts):
            raise ProblemError(f"--set {item!r}: the key must be SECTION.KEY, e.g. task.dt")
        try:
            v = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            v = value  # a bare word: a string
        sec = data.setdefault(parts[0], {})
        if not isinstance(sec, dict):
            raise ProblemError(f"{source}: {parts[0]}: is not a section")
        sec[parts[1]] = v
    return data


def load_problem(path, overrides=None) -> Problem:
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


def builtin_problem(name: str | None = None, overrides=None) -> Problem:
    """A built-in problem of :mod:`cdmp.builtin` (default: the paper's Fig. 7 case)."""
    from .builtin import DEFAULT_PROBLEM, problem_dict
    name = name or DEFAULT_PROBLEM
    src = f"builtin:{name}"
    return problem_from_dict(apply_overrides(problem_dict(name), overrides, src), source=src)

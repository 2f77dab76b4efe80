"""What one :func:`cdmp.certify` call works on: its checked options, the task and the findings so far."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..choices import CERTIFY_METHODS, FILTERS, VERTEX_MODES
from ..errors import InvalidParameterError
from ..limits import Envelope, Limits
from ..model.primitive import CompositeDMP
from ..validate import choice, number
from .certificate import FILTER_ONLY_LIMITS, LIMIT_NAMES
from .rollouts import Roller
from .scenarios import Nominal, nominal_task

__all__ = ["Options", "Findings", "Context", "VERTEX_MODES", "DEFAULT_DT", "MAX_EFFORT", "checked_effort",
           "scaled_budget"]

#: s, the RK4 step certified by default (the planner's).
DEFAULT_DT = 0.001
#: The largest ``effort`` of :func:`cdmp.certify` (1000 times the default budget).
MAX_EFFORT = 1000.0


@dataclass(frozen=True)
class Options:
    """The checked arguments of :func:`cdmp.certify` (see there)."""

    method: str = "auto"
    dt: float = DEFAULT_DT
    filter: str | None = None
    samples: int = 64
    seed: object = 0
    search_starts: int = 3
    search_evals: int = 120
    search_dt: float | None = None
    recheck: int = 8
    horizon: float = 1.5
    goal_motion_duration: float | None = None
    vertex_mode: str = "displacement"
    effort: float = 1.0

    @classmethod
    def checked(cls, *, method: str, dt: float | None, filter: str | None, samples: int, seed: object,
                search_starts: int, search_evals: int, search_dt: float | None, recheck: int, horizon: float,
                goal_motion_duration: float | None, vertex_mode: str, effort: float = 1.0) -> Options:
        """Validated options (:class:`~cdmp.InvalidParameterError` naming the argument).

        ``samples``, ``search_evals``, ``search_starts`` and ``recheck`` are stored scaled by
        ``effort`` (:func:`scaled_budget`): the budget that runs.
        """
        if filter is not None and choice(filter, FILTERS, "filter (None, 'none', 'qp' or 'temporal')") == "none":
            filter = None
        try:
            np.random.default_rng(seed)
        except (TypeError, ValueError) as e:
            raise InvalidParameterError(f"seed must be an integer >= 0 (or None), got {seed!r:.60}") from e
        count = lambda v, name, lo=0: number(v, name, integer=True, lo=lo)
        if goal_motion_duration is not None:      # checked, kept as given (it is stated as given)
            number(goal_motion_duration, "goal_motion_duration", nonneg=True, unit="s")
        effort = checked_effort(effort)
        budget = scaled_budget(effort, samples=count(samples, "samples"),
                               search_evals=count(search_evals, "search_evals"),
                               search_starts=count(search_starts, "search_starts"),
                               recheck=count(recheck, "recheck", 1))
        return cls(
            method=choice(method, CERTIFY_METHODS, "method"),
            dt=DEFAULT_DT if dt is None else number(dt, "dt", positive=True, unit="s"),
            filter=filter, seed=seed, **budget,
            search_dt=None if search_dt is None else number(search_dt, "search_dt", positive=True, unit="s"),
            horizon=number(horizon, "horizon", positive=True),
            goal_motion_duration=goal_motion_duration,
            vertex_mode=choice(vertex_mode, VERTEX_MODES, "vertex_mode"), effort=effort)


def checked_effort(effort: object) -> float:
    """``effort`` as a float in ``(0, MAX_EFFORT]`` (:class:`~cdmp.InvalidParameterError` saying the fix)."""
    fix = (f"give effort as a number in (0, {MAX_EFFORT:g}]: 1.0 is the default budget, 2.0 doubles the "
           "samples and search rollouts, 0.5 halves them")
    try:
        x = number(effort, "effort", positive=True, hi=MAX_EFFORT)
    except InvalidParameterError as e:
        raise InvalidParameterError(f"{e}; {fix}") from None
    return x


def scaled_budget(effort: float, **counts: int) -> dict:
    """Each count times ``effort``, rounded up (``ceil``); ``recheck`` stays at least 1."""
    out = {k: int(math.ceil(v * effort - 1e-9)) for k, v in counts.items()}
    if "recheck" in out:
        out["recheck"] = max(1, out["recheck"])
    return out


@dataclass
class Findings:
    """Per limit: how it was decided, the verdict and numbers (filled in step by step)."""

    method: dict = field(default_factory=dict)
    verdict: dict = field(default_factory=dict)
    peak: dict = field(default_factory=dict)
    sampled_peak: dict = field(default_factory=dict)
    worst: dict = field(default_factory=dict)
    statements: dict = field(default_factory=dict)
    details: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)

    def decide(self, name: str, method: str, verdict: str, peak: float | None = None,
               sampled_peak: float | None = None) -> None:
        """Record limit ``name``'s method and verdict (and its peaks, when given)."""
        self.method[name], self.verdict[name] = method, verdict
        if peak is not None:
            self.peak[name], self.sampled_peak[name] = peak, sampled_peak


@dataclass
class Context:
    """The model, limits, envelope, nominal task and options of one certification.

    Attributes
    ----------
    lims : limit name -> bound
    names : the limits set, in :data:`~cdmp.verification.certificate.LIMIT_NAMES` order
    rollers : every :class:`~cdmp.verification.rollouts.Roller` made (their counts add up to
        ``n_scenarios``)
    """

    model: CompositeDMP
    limits: Limits
    env: Envelope
    nom: Nominal
    opts: Options
    lims: dict = field(default_factory=dict)
    names: list = field(default_factory=list)
    rollers: list = field(default_factory=list)
    client: object = None        # a dask.distributed Client: rollouts spread over its workers

    @classmethod
    def of(cls, model: CompositeDMP, limits: Limits, envelope: Envelope | None, nominal: dict | None,
           opts: Options) -> Context:
        """Checked inputs (:class:`~cdmp.InvalidParameterError` naming the wrong one)."""
        if not isinstance(model, CompositeDMP):
            raise InvalidParameterError(f"model must be a cdmp.CompositeDMP, got {type(model).__name__}")
        if not isinstance(limits, Limits):
            raise InvalidParameterError(f"limits must be a cdmp.Limits, got {type(limits).__name__}")
        if not limits.items():
            raise InvalidParameterError("limits has no bound set; give e.g. Limits(linear_velocity=0.25)")
        env = Envelope() if envelope is None else envelope
        if not isinstance(env, Envelope):
            raise InvalidParameterError(f"envelope must be a cdmp.Envelope or None, got {type(env).__name__}")
        lims = dict(limits.items())
        jerk = [n for n in FILTER_ONLY_LIMITS if n in lims]
        if jerk and opts.filter is None:
            raise InvalidParameterError(
                f"{', '.join(jerk)}: jerk bounds are enforced by the planner's filter, and certify "
                f"certifies them only with filter='qp' or 'temporal'; pass filter=..., or certify the "
                f"unfiltered DMP without them (cdmp.Limits(...) without linear_jerk / angular_jerk)")
        return cls(model=model, limits=limits, env=env, nom=nominal_task(model, nominal), opts=opts,
                   lims=lims, names=[n for n in LIMIT_NAMES if n in lims])

    # ---- what the envelope and the model allow ----------------------------------------------
    @property
    def static_goal(self) -> bool:
        return self.env.goal_speed == 0

    @property
    def linear_ok(self) -> bool:
        """The position DMP's peaks over the displacement box are at its corners: diagonal or no
        scaling (affine in the goal, also for a goal moving at constant velocity), or rotation
        scaling with a static goal (every run is the reproduction mapped by ``s R``, so its speeds,
        accelerations and jerks are ``s = |d|/|d_d|`` times the reproduction's: convex in ``d``)."""
        sc = self.model.params.spatial_scaling
        return sc in ("diagonal", "none") or (sc == "rotation" and self.static_goal)

    @property
    def adaptive(self) -> bool:
        return bool(self.model.params.tau_adaptation)

    @property
    def k0(self) -> float:
        return self.env.time_scale[0]

    def roller(self, names: list, dt: float | None = None) -> Roller:
        """A new :class:`Roller` for limits ``names`` at step ``dt`` (default: the certified dt)."""
        o = self.opts
        r = Roller(self.model, o.dt if dt is None else dt, o.horizon, o.goal_motion_duration, names, self.nom,
                   client=self.client)
        self.rollers.append(r)
        return r

"""The constrained-fit problem: validated options, scenarios, affine rollouts, margins, objective.

:func:`check_options` validates every input of
:func:`~cdmp.fitting.constrained.fit_constrained` before any work; :func:`build_problem`
assembles what the solvers need (:class:`Problem`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca

from ...choices import NLP_SOLVERS
from ...demonstration import Demonstration
from ...errors import InfeasibleLimitsError, InvalidParameterError, SolverError
from ...limits import Envelope, Limits
from ...model.primitive import CompositeDMP
from ...validate import choice, number
from ..targets import forcing_targets
from .objective import (
    demo_at,
    forcing_objective,
    orientation_objective,
    orientation_quadratic,
    position_trajectory_term,
    quad_forcing,
)
from .orientation import OrientationNLP
from .qp import PositionQP, position_blocks
from .rollout import AffineRollout, PrefixRolls, affine_rollouts
from .scenarios import NORMS, ORIENTATION_LIMITS, POSITION_LIMITS, scenarios
from .structure import affine_structure
from .verify import dense_peaks, grid_margins

__all__ = ["SOLVERS", "OPTIONS", "MAX_GRID_DT", "Options", "Problem", "check_options", "build_problem"]

#: ``solver``: QP for the affine position part and IPOPT for orientation, or IPOPT for both.
SOLVERS = NLP_SOLVERS
#: The keyword options of ``fit_constrained`` (``cdmp.fit(..., nlp_options=...)``).
OPTIONS = ("dt", "horizon", "trajectory_weight", "ridge", "norm", "solver", "verify_dt", "tol",
           "max_refinements", "max_iter", "ipopt_options", "margins", "verify_samples", "verify_evals", "seed",
           "exchange_rounds", "check_dt")
#: s, the coarsest constraint grid accepted (and the coarsest envelope-check grid).
MAX_GRID_DT = 0.05
#: The envelope check's rollouts are ``CHECK_FACTOR`` times coarser than the constraint grid
#: by default (``check_dt``): their sampled peaks are within ~1.5e-4 relative of the dense
#: bounded ones on the pouring envelopes (3.7e-5 at ``dt``), and they only rank the points;
#: the rechecks at ``verify_dt`` decide.
CHECK_FACTOR = 2


@dataclass
class Options:
    """Validated options of the constrained fit (see ``fit_constrained``); ``factor`` is
    ``dt / verify_dt`` (an integer), ``mu`` the trajectory weight, ``check_dt`` the spacing of
    the envelope check's rollouts (an integer multiple of ``dt``)."""

    dt: float
    horizon: float
    mu: float
    ridge: float
    norm: str
    solver: str
    verify_dt: float
    factor: int
    tol: float
    max_refinements: int
    max_iter: int
    ipopt_options: dict | None
    margins: dict | None
    verify_samples: int = 32
    verify_evals: int = 120
    seed: int = 0
    exchange_rounds: int = 10
    check_dt: float = 0.0


@dataclass
class Problem:
    """Everything the solvers need. ``bounds`` (imposed, ``limits - margins``) is tightened in
    place by the dense verification; ``peaks_ls`` are the warm start's dense peaks per scenario."""

    model: CompositeDMP
    demo: Demonstration
    limits: dict
    time_scale: float
    envelope: Envelope | None
    opts: Options
    affine: dict
    scenarios: list
    ars: list[AffineRollout]
    t_build: float
    names: list
    margins: dict
    bounds: dict
    peaks_ls: list
    targets: tuple
    position: PositionQP
    orientation: OrientationNLP | None
    n_initial: int = 0
    #: dense rollouts continued from an earlier one of the same beginning (scenarios that
    #: differ only in when the goal stops)
    dense: PrefixRolls = field(default_factory=lambda: PrefixRolls(8))

    def add_scenarios(self, new: list[dict]) -> None:
        """Constrain the scenarios ``new`` too (found violated by the envelope probe): their
        affine rollouts join the position blocks and the orientation NLP; a larger grid margin
        tightens the imposed bound by the difference."""
        opts = self.opts
        ars = affine_rollouts(self.model, new, opts.dt, opts.horizon)
        peaks_ls, margins = _warm_start_peaks(self.model, ars, self.names, opts, self.dense)
        for k, m in margins.items():
            if m > self.margins[k]:
                self.bounds[k] -= m - self.margins[k]
                self.margins[k] = m
        self.scenarios += new
        self.ars += ars             # (in place: the orientation NLP holds this same list)
        self.peaks_ls += peaks_ls
        for k in self.position.names:
            self.position.blocks[k] += position_blocks(ars, k)

    @property
    def time_scales(self) -> list[float]:
        """The time scale of every scenario."""
        return [s["time_scale"] for s in self.scenarios]

    @property
    def orientation_names(self) -> list[str]:
        """The orientation limits that are set."""
        return [] if self.orientation is None else self.orientation.names


def check_options(model: CompositeDMP, demo: Demonstration, limits: Limits | dict | None, time_scale: float,
                  envelope: Envelope | None, unknown: dict, *, dt: float, horizon: float,
                  trajectory_weight: float, ridge: float | None, norm: str, solver: str, verify_dt: float | None,
                  tol: float, max_refinements: int, max_iter: int, ipopt_options: dict | None,
                  margins: dict | None, verify_samples: int = 32, verify_evals: int = 120, seed: int = 0,
                  exchange_rounds: int = 10, check_dt: float | None = None) -> tuple[dict, float, Options]:
    """The limits (name -> bound), the time scale and the :class:`Options`, validated.

    Raises
    ------
    InvalidParameterError : an unknown option, missing or unusable limits, a value out of range
    """
    if unknown:
        raise InvalidParameterError(f"unknown constrained-fit option(s) {sorted(unknown)}; valid: "
                                    + ", ".join(OPTIONS))
    if not isinstance(model, CompositeDMP):
        raise InvalidParameterError(f"model must be a cdmp.CompositeDMP (fitted by lstsq), got {type(model).__name__}")
    if not isinstance(demo, Demonstration) or demo.has_orientation != model.has_orientation:
        raise InvalidParameterError("demo must be the cdmp.Demonstration the model was fitted to "
                                    "(both with orientation or both position-only)")
    lim = _check_limits(model, limits)
    if envelope is not None and not isinstance(envelope, Envelope):
        raise InvalidParameterError(f"envelope must be a cdmp.Envelope, got {type(envelope).__name__}")
    time_scale = number(time_scale, "time_scale", positive=True)
    dt = number(dt, "dt", positive=True, unit="s")
    horizon = number(horizon, "horizon (in units of tau)", lo=1.0)
    mu = number(trajectory_weight, "trajectory_weight", nonneg=True)
    if dt > MAX_GRID_DT:
        raise InvalidParameterError(f"dt = {dt} s is too coarse for the constraint grid; use <= {MAX_GRID_DT} s")
    choice(norm, NORMS, "norm")
    choice(solver, SOLVERS, "solver")
    ridge = model.params.ridge if ridge is None else number(ridge, "ridge", nonneg=True)
    verify_dt = dt / 10 if verify_dt is None else number(verify_dt, "verify_dt", positive=True, hi=dt, unit="s")
    factor = max(1, int(round(dt / verify_dt)))
    if ipopt_options is not None and not isinstance(ipopt_options, dict):
        raise InvalidParameterError(f"ipopt_options must be a dict of IPOPT options, got {ipopt_options!r:.60}")
    opts = Options(dt=dt, horizon=horizon, mu=mu, ridge=ridge, norm=norm, solver=solver, verify_dt=dt / factor,
                   factor=factor, tol=number(tol, "tol", positive=True),
                   max_refinements=number(max_refinements, "max_refinements", integer=True, nonneg=True),
                   max_iter=number(max_iter, "max_iter", integer=True, positive=True),
                   ipopt_options=ipopt_options, margins=_check_margins(margins, lim),
                   verify_samples=number(verify_samples, "verify_samples", integer=True, nonneg=True),
                   verify_evals=number(verify_evals, "verify_evals", integer=True, nonneg=True),
                   seed=number(seed, "seed", integer=True, nonneg=True),
                   exchange_rounds=number(exchange_rounds, "exchange_rounds", integer=True, nonneg=True),
                   check_dt=_check_dt(check_dt, dt))
    if envelope is not None:
        _check_goal_speed(envelope, lim)
    return lim, time_scale, opts


def _check_dt(check_dt: float | None, dt: float) -> float:
    """The envelope check's spacing: default ``CHECK_FACTOR * dt`` (``dt`` where that exceeds
    :data:`MAX_GRID_DT`); given, an integer multiple of ``dt`` up to :data:`MAX_GRID_DT` (the
    goal's stop of a task it finds is on its grid, hence on the constraint grid too)."""
    if check_dt is None:
        return CHECK_FACTOR * dt if CHECK_FACTOR * dt <= MAX_GRID_DT * (1 + 1e-12) else dt
    c = number(check_dt, "check_dt", positive=True, unit="s")
    k = round(c / dt)
    if k < 1 or abs(c / dt - k) > 1e-9 * k or c > MAX_GRID_DT * (1 + 1e-12):
        raise InvalidParameterError(f"check_dt = {c:g} s must be an integer multiple of dt = {dt:g} s "
                                    f"and at most {MAX_GRID_DT} s")
    return k * dt


def _check_goal_speed(env: Envelope, lim: dict) -> None:
    """A DMP that follows a moving goal moves with it (``p' = g' - z_p / tau``, and ``z_p -> 0``
    while the goal keeps moving): no weights keep ``|p'|`` below the goal's speed."""
    v = lim.get("linear_velocity")
    if v is not None and env.goal_speed >= v:
        raise InfeasibleLimitsError(
            f"linear_velocity = {v:g} m/s cannot be met for goals moving at up to goal_speed = "
            f"{env.goal_speed:g} m/s: a DMP following a moving goal moves with it (its velocity tends to the "
            f"goal's). Raise linear_velocity above {env.goal_speed:g} m/s or lower the envelope's goal_speed",
            smallest_feasible={"linear_velocity": env.goal_speed})


def _check_limits(model, limits) -> dict:
    if isinstance(limits, dict):
        limits = Limits.from_dict(limits)
    if limits is None or not isinstance(limits, Limits) or not limits.items():
        raise InvalidParameterError("method='nlp' needs limits, e.g. limits=cdmp.Limits(linear_velocity=0.25)")
    lim = dict(limits.items())
    jerk = [k for k in ("linear_jerk", "angular_jerk") if k in lim]
    if jerk:
        raise InvalidParameterError(f"{', '.join(jerk)}: the constrained fit bounds velocities and "
                                    f"accelerations; jerk bounds are the planner's (cdmp.Planner enforces "
                                    f"them on the emitted poses). Fit without them")
    if not model.has_orientation and any(k in lim for k in ORIENTATION_LIMITS):
        raise InvalidParameterError("angular limits given, but the demonstration has no orientation")
    return lim


def _check_margins(margins, lim) -> dict | None:
    if margins is None:
        return None
    if not isinstance(margins, dict) or set(margins) - set(lim):
        raise InvalidParameterError(f"margins must be a dict keyed by the limits that are set ({sorted(lim)}), "
                                    f"got {margins!r:.80}")
    return {k: number(v, f"margins[{k!r}]", nonneg=True) for k, v in margins.items()}


def build_problem(model: CompositeDMP, demo: Demonstration, lim: dict, time_scale: float,
                  envelope: Envelope | None, opts: Options) -> Problem:
    """Scenarios, affine rollouts, warm-start peaks and grid margins, imposed bounds, objective.

    Raises
    ------
    SolverError : the model's step is not affine in the weights
    InvalidParameterError : a bound is below its grid margin (use a finer ``dt``), bad scenarios
    """
    aff = affine_structure(model.structure)
    if not (aff["phase_tau_free"] and aff["state_affine"] and aff["decoupled"] and aff["init_free"]):
        raise SolverError(f"the model's step is not affine in the weights ({aff}); constrained fitting "
                          "needs phase and tau independent of the weights", status="structure")
    scen = scenarios(model, time_scale, envelope, opts.horizon)
    t0 = time.perf_counter()
    ars = affine_rollouts(model, scen, opts.dt, opts.horizon)
    t_build = time.perf_counter() - t0
    names = list(lim)
    dense = PrefixRolls(8)
    peaks_ls, margins = _warm_start_peaks(model, ars, names, opts, dense)
    bounds = {k: lim[k] - margins[k] for k in names}
    for k in names:
        if bounds[k] <= 0:
            raise InvalidParameterError(f"{k} = {lim[k]} is below the grid margin {margins[k]:.3g}; "
                                        "use a finer dt")
    targets = forcing_targets(model, demo)
    objs = forcing_objective(model, targets, opts.ridge)
    pd, eod = demo_at(demo, ars[0].t / ars[0].scenario["time_scale"])
    position = _position_problem(ars, objs["position"], pd, demo, names, opts.mu)
    ori_names = [k for k in names if k in ORIENTATION_LIMITS]
    onlp = None
    if model.has_orientation and ori_names:
        w = ca.MX.sym("w_o", ars[0].weights.length("w_o"))
        onlp = OrientationNLP(model, ars, ori_names, w, orientation_objective(objs["orientation"], w, ars[0], eod,
                                                                              opts.mu), opts.norm)
        onlp.quad = orientation_quadratic(objs["orientation"], ars[0], eod, opts.mu)
    return Problem(model, demo, lim, time_scale, envelope, opts, dict(aff), scen, ars, t_build, names, margins,
                   bounds, peaks_ls, targets, position, onlp, len(scen), dense)


def _warm_start_peaks(model, ars, names, opts, cache=None):
    """Dense peaks of the warm start per scenario, and the grid margin per limit (the largest
    over the scenarios; ``opts.margins`` replaces the estimate of the limits it names)."""
    peaks_ls, margins = [], {k: 0.0 for k in names}
    for ar in ars:
        pk, tr = dense_peaks(model, ar.scenario, ar.t[-1], opts.verify_dt, names, opts.norm, cache=cache)
        peaks_ls.append(pk)
        for k, m in grid_margins(ar, tr, names, opts.factor).items():
            margins[k] = max(margins[k], m)
    margins.update(opts.margins or {})
    return peaks_ls, margins


def _position_problem(ars, obj, pd, demo, names, mu) -> PositionQP:
    """The position QP: forcing objective, plus the trajectory term when ``mu > 0``."""
    H, q, c = quad_forcing(obj)
    if mu > 0:
        dH, dq, dc = position_trajectory_term(ars[0], pd, demo, mu)
        H, q, c = H + dH, q + dq, c + dc
    pos_names = [k for k in names if k in POSITION_LIMITS]
    return PositionQP(H, q, c, {k: position_blocks(ars, k) for k in pos_names}, pos_names)

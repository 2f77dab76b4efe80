"""The envelope check of the constrained fit: the worst task of the whole envelope for given weights.

The envelope is the unit cube of :class:`~cdmp.fitting.constrained.scenarios.EnvelopeCube`. The
check mirrors the structure of :func:`cdmp.certify`'s search (the two are separate codes: the
fitting and verification layers do not import each other), and searches every limit on its own:

1. points where peaks usually are, rolled out at the grid ``dt``: the box corners with the goal
   moving along, and rotated about, the weights' own peak directions
   (:meth:`~cdmp.fitting.constrained.scenarios.EnvelopeCube.aligned`); *structured starts* on the
   spheres of the goal-velocity and goal-rotation balls, the other coordinates neutral (box
   centres, smallest time scale, the goal moving ``kappa tau_d``, as :func:`cdmp.certify` assumes):
   the 6 axis directions and the 8 cube corners mapped onto the sphere, and the directions of the
   neutral task's still-goal rollout (``+-`` velocity and acceleration at their peaks for the goal
   velocity; ``+-`` angular velocity and angular acceleration at their peaks and ``+-`` the
   rotation from the start to the goal orientation for the goal rotation); ``samples`` seeded
   points (:meth:`~cdmp.fitting.constrained.scenarios.EnvelopeCube.random`);
2. per limit: *block combinations* (the box coordinates of the 2 highest corner points crossed
   with, per ball, the 2 highest sphere points for this limit), then a compass search from the
   :data:`PROBE_STARTS` highest distinct points for this limit, ``evals`` rollouts per limit
   (steps ``PROBE_STEP -> PROBE_STEP_MIN``; ball coordinates are kept inside their balls, so a
   step off a sphere lands on it and the search moves along the sphere too);
3. per limit the :data:`PROBE_RECHECK_PER_LIMIT` highest distinct points, and the highest overall
   up to :data:`PROBE_RECHECK`, rolled out again at ``verify_dt`` with the inter-sample bound of
   :func:`~cdmp.fitting.constrained.verify.dense_peaks`: only those decide.

Every rollout serves every limit (one record per point).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from ... import quaternion as Q
from ...model.primitive import CompositeDMP
from .rollout import PrefixRolls, grid_peaks, task_duration
from .scenarios import EnvelopeCube, on_grid, rollout_kwargs
from .verify import dense_peaks

__all__ = ["Probe", "probe_envelope", "structured_points", "PROBE_STEP", "PROBE_STEP_MIN", "PROBE_STARTS",
           "PROBE_RECHECK", "PROBE_RECHECK_PER_LIMIT", "BALL_DIRECTIONS"]

#: Initial and smallest step of the compass search (unit-cube units).
PROBE_STEP = 0.25
PROBE_STEP_MIN = 1.0 / 128
#: Compass searches per limit, started from its highest distinct points.
PROBE_STARTS = 3
#: Points rolled out again at ``verify_dt``: per limit its highest distinct ones, and in all at
#: least this many (the highest overall).
PROBE_RECHECK_PER_LIMIT = 3
PROBE_RECHECK = 6
#: Unit directions put on the sphere of a ball: the 6 axis directions and the 8 cube corners.
BALL_DIRECTIONS = tuple([s * np.eye(3)[i] for i in range(3) for s in (1.0, -1.0)]
                        + [np.array(c, float) / np.sqrt(3.0) for c in itertools.product((1, -1), repeat=3)])


@dataclass
class Probe:
    """What :func:`probe_envelope` found: the rechecked scenarios with their dense peaks, worst
    first (``ratio``: the largest peak / limit), and the rollouts it spent."""

    scenarios: list
    peaks: list
    ratios: list
    n_sampled: int
    n_searched: int
    n_dense: int
    record: _Record | None = None

    @property
    def worst(self) -> float:
        return self.ratios[0] if self.ratios else 0.0


def _dims(cube: EnvelopeCube, kinds: str) -> list[int]:
    memo = cube.__dict__.setdefault("_dims_of", {})      # (asked for every rollout of the search)
    if kinds not in memo:
        memo[kinds] = [j for j, (kd, _) in enumerate(cube.dims) if kd in kinds]
    return memo[kinds]


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    """``np.allclose(a, b)`` (default tolerances) of finite vectors, without its overhead."""
    return bool((np.abs(a - b) <= 1e-8 + 1e-5 * np.abs(b)).all())


def canonical(cube: EnvelopeCube, u: np.ndarray) -> np.ndarray:
    """``u`` clipped to the cube with its ball parts inside their balls (the same scenario:
    :meth:`EnvelopeCube.scenario` projects a ball part outside its ball onto the sphere)."""
    u = np.clip(np.asarray(u, float), 0.0, 1.0)
    for kind in "rv":
        j = _dims(cube, kind)
        if j:
            c = 2.0 * u[j] - 1.0
            n = float(np.linalg.norm(c))
            if n > 1.0:
                u[j] = 0.5 * (c / n + 1.0)
    return u


def neutral(cube: EnvelopeCube) -> np.ndarray:
    """Box centres, the smallest time scale, no rotation, a still goal (that would move
    ``kappa tau_d``)."""
    u = np.full(cube.k, 0.5)
    u[_dims(cube, "k")] = 0.0
    u[_dims(cube, "t")] = 1.0 / cube.horizon
    return u


def _at_peak(y: np.ndarray | None) -> list[np.ndarray]:
    if y is None:
        return []
    d = y[int(np.argmax(np.linalg.norm(y, axis=1)))]
    return [d, -d] if np.linalg.norm(d) > 1e-12 else []


def structured_points(cube: EnvelopeCube, model: CompositeDMP) -> tuple[list[np.ndarray], list[str]]:
    """Neutral points with one ball on its sphere (see the module docstring), and the ball
    (``"ball-r"`` or ``"ball-v"``) each is on."""
    vb, rb = _dims(cube, "v"), _dims(cube, "r")
    if not (vb or rb):
        return [], []
    u0 = neutral(cube)
    still = dict(cube.scenario(u0))
    still.pop("goal_velocity", None)
    still.pop("goal_motion_duration", None)
    if model.has_orientation:
        still["goal_orientation"] = np.asarray(model.goal_orientation, float)
    tr = model.rollout(dt=0.01, duration=cube.horizon * still["time_scale"] * model.tau_d,
                       **rollout_kwargs(model, still))
    extra = {"v": _at_peak(tr.velocity) + _at_peak(tr.acceleration)}
    if rb:
        e = Q.to_rotation_vector(Q.multiply(still["goal_orientation"], Q.conjugate(model.start_orientation)))
        extra["r"] = _at_peak(tr.angular_velocity) + _at_peak(tr.angular_acceleration)
        extra["r"] += [e, -e] if np.linalg.norm(e) > 1e-12 else []
    pts, tags = [], []
    for kind, j in (("r", rb), ("v", vb)):
        if not j:
            continue
        for d in list(BALL_DIRECTIONS) + extra[kind]:
            u = u0.copy()
            u[j] = 0.5 * (np.asarray(d, float) / np.linalg.norm(d) + 1.0)
            pts.append(u)
            tags.append(f"ball-{kind}")
    return pts, tags


@dataclass
class _Record:
    """Every coarse rollout of one check, looked up by its canonical point."""

    U: list = field(default_factory=list)
    tags: list = field(default_factory=list)
    R: list = field(default_factory=list)        # (L,) peak / limit per rollout
    index: dict = field(default_factory=dict)
    spent: dict = field(default_factory=dict)    # limit column -> compass rollouts so far
    n_random: int = 0                            # seeded points so far
    dense: dict = field(default_factory=dict)    # rollout index -> (ratio, scenario, peaks) at dense dt
    starts: dict = field(default_factory=dict)   # limit column -> compass starts [x, f, h]
    # coarse rollouts continued from an earlier one of the same beginning (points that differ
    # only in the goal's motion time)
    coarse: PrefixRolls = field(default_factory=lambda: PrefixRolls(64))

    def column(self, j: int) -> np.ndarray:
        return np.array([r[j] for r in self.R])


def _distinct_top(rec: _Record, score: np.ndarray, n: int, taken: list, sep: float) -> list[int]:
    """Indices of the ``n`` highest ``score`` points at least ``sep`` (max-norm) from each other
    and from ``taken``."""
    out: list[int] = []
    for i in np.argsort(-score, kind="stable"):
        if len(out) >= n:
            break
        if all(np.abs(rec.U[i] - t).max() >= sep for t in taken + [rec.U[q] for q in out]):
            out.append(int(i))
    return out


def _combinations(cube: EnvelopeCube, rec: _Record, j: int, top: int = 2) -> list[np.ndarray]:
    """Box coordinates of the ``top`` highest corner points of column ``j`` crossed with, per
    ball, the ball coordinates of its ``top`` highest sphere points (time scale smallest)."""
    blocks = [("corner", _dims(cube, "pg")), ("ball-r", _dims(cube, "r")), ("ball-v", _dims(cube, "vt"))]
    col = rec.column(j)
    choices = []
    for tag, dims in blocks:
        if not dims:
            continue
        vals: list[np.ndarray] = []
        for i in sorted((i for i, t in enumerate(rec.tags) if t == tag), key=lambda i: -col[i]):
            v = rec.U[i][dims]
            if not any(_close(v, w) for w in vals):
                vals.append(v)
            if len(vals) >= top:
                break
        if vals:
            choices.append((dims, vals))
    if len(choices) < 2:
        return []
    out = []
    for combo in itertools.product(*(vals for _, vals in choices)):
        u = neutral(cube)
        for (dims, _), v in zip(choices, combo):
            u[dims] = v
        out.append(u)
    return out


def probe_envelope(model: CompositeDMP, env, lim: dict, norm: str, horizon: float, coarse_dt: float,
                   dense_dt: float, samples: int, evals: int, seed: int = 0, record: _Record | None = None,
                   early: bool = False, dense_cache: PrefixRolls | None = None) -> Probe:
    """Look for the worst task of the whole envelope for the weights of ``model`` (see the
    module docstring): ``samples`` seeded points, ``evals`` compass rollouts per limit at
    ``coarse_dt``; the decision from rollouts at ``dense_dt``.

    ``record``: the :attr:`Probe.record` of an earlier check *of the same weights, envelope and
    limits*; this check continues it (its rollouts are not repeated and count toward ``samples``
    and ``evals``, the new seeded points come from ``seed``).

    ``early``: a check that looks for tasks to constrain (not the one that decides) ends a
    limit's compass search once one of its starts has converged at a point over that limit.
    ``dense_cache``: where the rechecks at ``dense_dt`` are continued from and kept
    (:class:`~cdmp.fitting.constrained.rollout.PrefixRolls`; default one of this check).
    """
    cube = EnvelopeCube(model, env, horizon)
    if cube.k == 0 or samples <= 0:
        return Probe([], [], [], 0, 0, 0)
    names = list(lim)
    bl = np.array([lim[k] for k in names], float)
    rec = _Record() if record is None else record
    fine = PrefixRolls(8) if dense_cache is None else dense_cache
    n_before = len(rec.U)

    def scen(u):
        return on_grid(model, cube.scenario(u), coarse_dt)

    def run(u, tag="poll") -> tuple[int, bool]:
        u = canonical(cube, u)
        key = tuple(np.round(u, 12))
        if key in rec.index:
            return rec.index[key], False
        pk = grid_peaks(model, scen(u), coarse_dt, horizon, names, norm, rec.coarse)
        rec.index[key] = len(rec.U)
        rec.U.append(u)
        rec.tags.append(tag)
        rec.R.append(np.array([pk[k] for k in names]) / bl)
        return rec.index[key], True

    rng = np.random.default_rng(seed)
    sp, st = structured_points(cube, model)
    al = cube.aligned(model)
    n_new = max(0, samples - rec.n_random)
    rec.n_random += n_new
    for u, tag in zip(al + sp + cube.random(rng, n_new), ["corner"] * len(al) + st + ["random"] * n_new):
        run(u, tag)
    n_sampled = len(rec.U) - n_before
    for j in range(len(names)):
        spent = rec.spent.get(j, 0) + sum(run(u, "combined")[1] for u in _combinations(cube, rec, j))
        # the starts in use (x, f, h), resumed when a check is continued; a converged start is
        # followed by the next highest distinct point while the budget lasts
        starts = rec.starts.setdefault(j, [])
        max_starts = PROBE_STARTS + evals // max(1, 2 * cube.k)
        while spent < evals:
            active = [st_ for st_ in starts if st_[2] >= PROBE_STEP_MIN]
            if early and any(st_[2] < PROBE_STEP_MIN and st_[1] > 1.0 for st_ in starts):
                break
            if not active:
                nxt = _distinct_top(rec, rec.column(j), 1, [st_[0] for st_ in starts], PROBE_STEP)
                if len(starts) >= max(PROBE_STARTS, max_starts) or not nxt:
                    break
                starts.append([rec.U[nxt[0]].copy(), rec.R[nxt[0]][j], PROBE_STEP])
                continue
            cur = active[0]
            x, fx, h = cur
            best = None
            for d in range(cube.k):
                for sgn in (1.0, -1.0):
                    c = x.copy()
                    c[d] += sgn * h
                    c = canonical(cube, c)
                    if _close(c, x) or spent >= evals:
                        continue
                    q, new = run(c)
                    spent += new
                    fc = rec.R[q][j]
                    if fc > fx * (1 + 1e-12) and (best is None or fc > best[1]):
                        best = (rec.U[q], fc)
            if best is None:
                cur[2] = h / 2
            else:
                cur[0], cur[1] = best[0].copy(), best[1]
        rec.spent[j] = spent
    chosen: list[int] = []
    for j in range(len(names)):
        chosen += _distinct_top(rec, rec.column(j), PROBE_RECHECK_PER_LIMIT, [rec.U[q] for q in chosen], 1e-9)
    overall = np.array([r.max() for r in rec.R])
    chosen += _distinct_top(rec, overall, max(0, PROBE_RECHECK - len(chosen)), [rec.U[q] for q in chosen], 1e-9)
    dense, n_dense = [], 0
    for q in chosen:
        if q not in rec.dense:        # (a continued check: the same weights, the same rollout)
            sc = scen(rec.U[q])
            pk, _ = dense_peaks(model, sc, task_duration(model, sc, horizon), dense_dt, names, norm, bounded=True,
                                cache=fine)
            rec.dense[q] = (max(pk[k] / lim[k] for k in names), sc, pk)
            n_dense += 1
        r, sc, pk = rec.dense[q]
        dense.append((r, dict(sc), dict(pk)))
    dense.sort(key=lambda r: -r[0])
    for n, (_, sc, _) in enumerate(dense):
        sc["name"] = f"probe{n}"
    return Probe([d[1] for d in dense], [d[2] for d in dense], [d[0] for d in dense], n_sampled,
                 len(rec.U) - n_before - n_sampled, n_dense, rec)

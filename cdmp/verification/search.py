"""The searched and sampled parts of a certificate: seeded sampling, structured starts, a best-first
compass search per limit, then the re-check at ``dt``.

The envelope is the unit cube of :class:`~cdmp.verification.scenarios.EnvelopeSpace`; one
:class:`SearchRecord` keeps every rollout, and every rollout serves every limit decided here (the
peak of a limit is the largest over all of them, whichever limit's search rolled it out).

Sampling (shared by the limits) rolls out the neutral point (box centres, ``kappa_min``, no
rotation, still goal), the corners of the position axes, ``samples`` seeded uniform points and
the envelope's extra samples (distinct scenarios only). ``method="sampling"`` stops there.

The search adds, once for all its limits, *structured starts* on the spheres of the goal-rotation
and goal-velocity balls (peaks of a ball are usually on its boundary), the other coordinates
neutral: the 6 axis directions and the 8 cube corners mapped onto the sphere, and the directions
of the neutral task's still-goal rollout (:func:`structure_directions`): for the goal velocity
``+-`` the velocity and the acceleration at their peaks, for the goal rotation ``+-`` the angular
velocity and angular acceleration at their peaks and ``+-`` the rotation from the start to the
goal orientation. Then per limit (``search_evals`` rollouts each):

1. *block combinations* (:func:`block_combinations`): the position coordinates of the 2 highest
   box corners crossed with, per ball, the 2 highest sphere points for this limit (at most 8);
2. a compass (pattern) search, *best-first*: each round polls the highest not yet converged of
   the ``search_starts`` starts (the highest distinct scenarios so far, a step apart in the
   max-norm; a converged start is replaced by the next one while the budget lasts): its ``2k``
   compass neighbours at step ``h`` (``0.25 -> 1/256`` of the cube), the repeat of its last
   successful move (doubled when repeated), the maximum of the per-axis parabolas through the
   last compass values, its balls pushed radially onto their spheres and ``kappa_min``; the
   batch is filled up to whole compiled batches with seeded random directions of step ``h`` in
   the ball coordinates. The best poll point replaces the start if it is higher by more than
   ``SUFFICIENT_INCREASE h^2`` (relative), else ``h`` halves. Ball coordinates are kept inside
   their balls (:meth:`~cdmp.verification.scenarios.EnvelopeSpace.canonical`), so a step off a
   sphere lands on it: the compass also moves along the ball surfaces.

When sampling and search ran at a ``search_dt`` coarser than ``dt``, the ``recheck`` highest
bounds and the 2 highest samples per limit are re-rolled at ``dt`` and only the rollouts at
``dt`` decide. The verdict is never ``"proved"``.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import numpy as np

from .. import quaternion as Q
from .context import Context, Findings
from .rollouts import BATCH, Roller
from .scenarios import BALL_KINDS, EnvelopeSpace, extra_scenario, scenario_json, scenario_key
from .statements import search_statement

__all__ = ["search_part", "compass_search", "structure_directions", "block_combinations", "SearchRecord", "SEARCH_STEP",
           "SEARCH_STEP_MIN", "SUFFICIENT_INCREASE", "COARSE_DT", "RECHECK_SAMPLED"]

#: Initial and smallest step of the compass search, in unit-cube coordinates.
SEARCH_STEP = 0.25
SEARCH_STEP_MIN = 1.0 / 256
#: s, the smallest default ``search_dt`` (``max(dt, COARSE_DT)``).
COARSE_DT = 0.005
#: A poll point replaces its start only if higher by ``SUFFICIENT_INCREASE h^2`` (relative; ``h`` the
#: step): tiny gains along insensitive axes do not keep a coarse step alive.
SUFFICIENT_INCREASE = 1e-2
#: Per limit, the highest samples re-rolled at ``dt`` besides the ``recheck`` highest bounds.
RECHECK_SAMPLED = 2


@dataclass
class SearchRecord:
    """Every rollout of one part at one dt, all limit columns, looked up by scenario.

    Attributes
    ----------
    U : unit-cube point of each rollout (None: an extra sample of the envelope)
    tags : what each rollout was: ``"neutral"``, ``"corner"``, ``"uniform"``, ``"extra"``,
        ``"ball-r"``/``"ball-v"`` (a structured start), ``"combined"``, ``"poll"`` or ``"recheck"``
    scenarios : the scenario of each rollout
    S, B, W : per rollout the sampled peak, the bounded peak and its time, (L,) each
    """

    U: list = field(default_factory=list)
    tags: list = field(default_factory=list)
    scenarios: list = field(default_factory=list)
    S: list = field(default_factory=list)
    B: list = field(default_factory=list)
    W: list = field(default_factory=list)
    index: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.scenarios)

    @staticmethod
    def key(sc: dict) -> tuple:
        return tuple(np.round(scenario_key(sc), 12))

    def run(self, roller: Roller, scenarios: list[dict], U: list | None = None,
            tags: str | list[str] = "poll") -> tuple[list[int], int]:
        """Roll out the scenarios not rolled out yet (tagged ``tags``); returns the record index of
        each and the number of new rollouts."""
        U = [None] * len(scenarios) if U is None else U
        tags = [tags] * len(scenarios) if isinstance(tags, str) else tags
        new, idx = [], []
        pending = {}
        for sc, u, tag in zip(scenarios, U, tags):
            k = self.key(sc)
            if k in self.index:
                idx.append(self.index[k])
            elif k in pending:
                idx.append(pending[k])
            else:
                pending[k] = len(self.scenarios) + len(new)
                idx.append(pending[k])
                new.append((k, sc, u, tag))
        if new:
            S, B, W = roller.run([sc for _, sc, _, _ in new])
            for q, (k, sc, u, tag) in enumerate(new):
                self.index[k] = len(self.scenarios)
                self.scenarios.append(sc)
                self.U.append(None if u is None else np.asarray(u, float))
                self.tags.append(tag)
                self.S.append(S[q])
                self.B.append(B[q])
                self.W.append(W[q])
        return idx, len(new)

    def column(self, j: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sampled peaks, bounded peaks and their times of limit column ``j``, one per rollout."""
        return (np.array([s[j] for s in self.S]), np.array([b[j] for b in self.B]),
                np.array([w[j] for w in self.W]))


# ---------------------------------------------------------------------------- the starts
def _initial_points(ctx: Context, space: EnvelopeSpace) -> tuple[list, list[dict], list[str], dict]:
    """Sampling: unit-cube points (None for extra samples), their scenarios, tags and counts."""
    o = ctx.opts
    rng = np.random.default_rng(o.seed)
    corners = space.corner_points() if space.k > 0 else []
    uniform = [rng.random(space.k) for _ in range(o.samples)] if space.k > 0 else []
    U = [space.neutral()] + corners + uniform
    scen = [space.scenario(u) for u in U]
    for extra in ctx.env.samples:
        scen.append(extra_scenario(ctx.model, extra, ctx.k0, ctx.nom))
        U.append(None)
    counts = {"corners": len(corners), "uniform": len(uniform), "extra": len(ctx.env.samples)}
    tags = ["neutral"] + ["corner"] * len(corners) + ["uniform"] * len(uniform) + ["extra"] * len(ctx.env.samples)
    return U, scen, tags, counts


def structure_directions(ctx: Context, space: EnvelopeSpace, dt: float) -> dict[str, list[np.ndarray]]:
    """Unit directions of the balls that matter for the neutral task's still-goal rollout (see
    the module docstring); computed from one :meth:`CompositeDMP.rollout` at ``dt``."""
    sc = space.scenario(space.neutral())
    m = ctx.model
    ori = m.has_orientation
    kw = dict(goal_orientation=sc["goal_orientation"], start_orientation=ctx.nom.start_orientation) if ori else {}
    tr = m.rollout(start_position=sc["start_position"], goal_position=sc["goal_position"],
                   time_scale=sc["time_scale"], dt=dt, duration=ctx.opts.horizon * sc["time_scale"] * m.tau_d, **kw)

    def at_peak(x: np.ndarray) -> list[np.ndarray]:
        n = np.linalg.norm(x, axis=1)
        d = x[int(np.argmax(n))]
        return [d, -d]
    out = {"v": at_peak(tr.velocity) + at_peak(tr.acceleration)}
    if ori:
        e = Q.log_error(sc["goal_orientation"], ctx.nom.start_orientation)
        out["r"] = at_peak(tr.angular_velocity) + at_peak(tr.angular_acceleration) + [e, -e]
    return out


def block_combinations(space: EnvelopeSpace, rec: SearchRecord, j: int, top: int = 2) -> list[np.ndarray]:
    """Points that combine, block by block, the best structured values of limit column ``j``: the
    position coordinates of the ``top`` highest box corners, and for each ball the coordinates of
    its ``top`` highest sphere points (``kappa`` at ``kappa_min``); none with fewer than 2 blocks."""
    pos = [d for d, (kind, _) in enumerate(space.dims) if kind in "pg"]
    blocks = [("corner", pos)] + [(f"ball-{kind}", space.ball(kind)) for kind in BALL_KINDS]
    choices = []
    for tag, dims in blocks:
        idx = sorted((i for i, t in enumerate(rec.tags) if t == tag and dims), key=lambda i: -rec.B[i][j])
        vals = []
        for i in idx:
            v = rec.U[i][dims]
            if not any(np.allclose(v, w) for w in vals):
                vals.append(v)
            if len(vals) >= top:
                break
        if vals:
            choices.append((dims, vals))
    if len(choices) < 2:
        return []
    out = []
    for combo in itertools.product(*(vals for _, vals in choices)):
        u = space.neutral()
        for (dims, _), v in zip(choices, combo):
            u[dims] = v
        out.append(u)
    return out


def _distinct_best(rec: SearchRecord, j: int, taken: list[np.ndarray], space: EnvelopeSpace) -> int | None:
    """The record index of the highest bound of column ``j`` at least a step (max-norm) from every
    ``taken`` point (None: there is none)."""
    idx = [i for i, u in enumerate(rec.U) if u is not None and np.isfinite(rec.B[i][j])]
    if not idx:
        return None
    X = np.array([space.canonical(rec.U[i]) for i in idx])
    ok = np.ones(len(idx), bool)
    if taken:
        ok = np.abs(X[:, None, :] - np.array(taken)[None, :, :]).max(axis=2).min(axis=1) >= SEARCH_STEP - 1e-12
    if not ok.any():
        return None
    B = np.array([rec.B[i][j] for i in idx])
    return idx[int(np.argmax(np.where(ok, B, -np.inf)))]


# ---------------------------------------------------------------------------- the compass search
@dataclass
class _Start:
    x: np.ndarray
    f: float
    h: float = SEARCH_STEP
    last: np.ndarray | None = None
    model: np.ndarray | None = None


def _poll(space: EnvelopeSpace, s: _Start, rng: np.random.Generator, is_new) -> list[np.ndarray]:
    """The poll points of start ``s`` (canonical, distinct, other than ``s.x``; ``is_new(point)``:
    not rolled out yet); see the module docstring."""
    k, x, h = space.k, s.x, s.h
    cand = []
    for d in range(k):
        for sgn in (1.0, -1.0):
            c = x.copy()
            c[d] += sgn * h
            cand.append(c)
    if s.last is not None:
        cand.append(x + s.last)
    if s.model is not None:
        cand.append(s.model)
    for kind in BALL_KINDS:
        if space.ball(kind):
            c = space.on_surface(x, kind)
            if c is not None:
                cand.append(c)
    for j, (kind, _) in enumerate(space.dims):
        if kind == "k" and x[j] > 0:
            c = x.copy()
            c[j] = 0.0
            cand.append(c)
    # random fill directions move the balls (curved surfaces) only, when there are balls
    free = [j for j, (kind, _) in enumerate(space.dims) if kind in BALL_KINDS] or list(range(k))
    out, seen, n_new = [], {space.key(x)}, 0
    for c in cand:
        c = space.canonical(c)
        kc = space.key(c)
        if kc not in seen:
            seen.add(kc)
            out.append(c)
            n_new += bool(is_new(c))
    for _ in range(4 * BATCH):          # fill the last compiled batch with random directions of step h
        if n_new % BATCH == 0:
            break
        z = np.zeros(k)
        z[free] = rng.normal(size=len(free))
        c = space.canonical(x + h * z / np.max(np.abs(z)))
        kc = space.key(c)
        if kc not in seen and is_new(c):
            seen.add(kc)
            out.append(c)
            n_new += 1
    return out


def compass_search(space: EnvelopeSpace, roller: Roller, rec: SearchRecord, j: int, budget: int, n_starts: int,
                   rng: np.random.Generator) -> tuple[int, int]:
    """Maximise the bound of limit column ``j``, best-first from the ``n_starts`` highest distinct
    points of ``rec``; every rollout goes to ``rec``.

    Returns
    -------
    (rollouts spent, starts used) : the last batch may overrun ``budget``.
    """
    combined = block_combinations(space, rec, j)
    _, spent = rec.run(roller, [space.scenario(u) for u in combined], combined, "combined") if combined else (0, 0)
    starts: list[_Start] = []

    def add_start() -> bool:
        i = _distinct_best(rec, j, [s.x for s in starts], space)
        if i is None:
            return False
        starts.append(_Start(x=space.canonical(rec.U[i]), f=float(rec.B[i][j])))
        return True

    for _ in range(n_starts):
        if not add_start():
            break
    # a start earns its place with one full compass poll: at most this many starts in all
    max_starts = n_starts + budget // max(1, 2 * space.k)
    while spent < budget and starts:
        active = [s for s in starts if s.h >= SEARCH_STEP_MIN]
        if not active:
            if len(starts) >= max_starts or not add_start():
                break
            continue
        s = max(active, key=lambda a: a.f)
        cand = _poll(space, s, rng, lambda c: rec.key(space.scenario(c)) not in rec.index)
        if not cand:
            s.h /= 2
            continue
        idx, n_new = rec.run(roller, [space.scenario(c) for c in cand], cand)
        spent += n_new
        vals = np.array([rec.B[i][j] for i in idx])
        _update(space, s, cand, vals)
    return spent, len(starts)


def _model_step(space: EnvelopeSpace, s: _Start, cand: list[np.ndarray], vals: np.ndarray) -> np.ndarray | None:
    """The maximum of the per-axis parabolas through the compass values at ``s.x`` (a diagonal
    quadratic model), each axis' step within ``[-h, h]``; None when no axis suggests a move."""
    h, f0 = s.h, s.f
    side = {}
    for c, v in zip(cand, vals):
        delta = c - s.x
        nz = np.flatnonzero(np.abs(delta) > 1e-12)
        if len(nz) == 1 and abs(abs(delta[nz[0]]) - h) < 1e-12:
            side[(int(nz[0]), float(np.sign(delta[nz[0]])))] = float(v)
    t = np.zeros(space.k)
    for d in range(space.k):
        fp, fm = side.get((d, 1.0)), side.get((d, -1.0))
        if fp is not None and fm is not None:
            a, b = (fp + fm - 2 * f0) / (2 * h * h), (fp - fm) / (2 * h)
            t[d] = np.clip(-b / (2 * a), -h, h) if a < 0 else (h * np.sign(b) if max(fp, fm) > f0 else 0.0)
        elif fp is not None and fp > f0:
            t[d] = h
        elif fm is not None and fm > f0:
            t[d] = -h
    if np.count_nonzero(np.abs(t) > 1e-12) < 1:
        return None
    return space.canonical(s.x + t)


def _update(space: EnvelopeSpace, s: _Start, cand: list[np.ndarray], vals: np.ndarray) -> None:
    """Move ``s`` to its best poll point if higher (remembering the move and the model step of
    this poll), else halve its step."""
    model = _model_step(space, s, cand, vals)
    b = int(np.argmax(vals))
    if vals[b] > s.f + abs(s.f) * max(1e-9, SUFFICIENT_INCREASE * s.h * s.h):
        move = cand[b] - s.x
        s.last = 2 * move if s.last is not None and np.allclose(move, s.last) else move
        s.x, s.f = cand[b], float(vals[b])
    else:
        s.h /= 2
        s.last = None
    s.model = model


# ---------------------------------------------------------------------------- the part
def _recheck(rec: SearchRecord, fine_rec: SearchRecord, fine: Roller, j: int, recheck: int) -> int:
    """Re-roll at the certified dt the ``recheck`` highest distinct bounds and the highest samples
    of column ``j``; returns the number of new rollouts at dt."""
    S, B, _ = rec.column(j)
    pick = [int(q) for q in np.argsort(-B, kind="stable")[:max(1, recheck)]]
    pick += [int(q) for q in np.argsort(-S, kind="stable")[:RECHECK_SAMPLED] if int(q) not in pick]
    _, n_new = fine_rec.run(fine, [rec.scenarios[q] for q in pick], [rec.U[q] for q in pick], "recheck")
    return n_new


def search_part(ctx: Context, names: list[str], found: Findings) -> None:
    """Sample (and, unless ``method="sampling"``, search) the envelope for limits ``names``."""
    o = ctx.opts
    space = EnvelopeSpace(ctx.model, ctx.env, ctx.nom)
    t0 = time.perf_counter()
    search_dt = max(o.dt, COARSE_DT) if o.search_dt is None else o.search_dt
    coarse = float(search_dt) != o.dt
    roller = ctx.roller(names, float(search_dt) if coarse else None)
    rec = SearchRecord()
    U, scen, tags, counts = _initial_points(ctx, space)
    _, n_sampling = rec.run(roller, scen, U, tags)
    found.seconds["sampling"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    do_search = o.method != "sampling" and space.k > 0 and o.search_evals > 0 and o.search_starts > 0
    n_boundary = 0
    if do_search and any(space.ball(kind) for kind in BALL_KINDS):
        pts, kinds = space.boundary_points(structure_directions(ctx, space, float(search_dt)))
        _, n_boundary = rec.run(roller, [space.scenario(u) for u in pts], pts, [f"ball-{kd}" for kd in kinds])
    rng = np.random.default_rng(o.seed)
    spent = {}
    for j, nm in enumerate(names):
        spent[nm] = (compass_search(space, roller, rec, j, o.search_evals, o.search_starts, rng)
                     if do_search else (0, 0))
    fine = ctx.roller(names) if coarse else None
    fine_rec = SearchRecord() if coarse else rec
    rechecked = {nm: (_recheck(rec, fine_rec, fine, j, o.recheck) if coarse else 0) for j, nm in enumerate(names)}
    for j, nm in enumerate(names):
        budget = {"sampling": n_sampling, "boundary": n_boundary, "search": spent[nm][0],
                  "recheck": rechecked[nm], "shared_by": len(names), "considered": len(rec),
                  "decided_by": len(fine_rec)}
        det = found.details.setdefault(nm, {})
        det.update(n_samples=n_sampling, search_dt=float(search_dt), n_search_evals=spent[nm][0],
                   n_search_starts=spent[nm][1], sampling=dict(counts, neutral=1))
        det.setdefault("budget", {}).update(budget)     # after the exact part's {"exact": n}, if it ran
        if coarse:
            found.details[nm]["rechecked_at_dt"] = rechecked[nm]
        S, B, W = fine_rec.column(j)
        verdict = _decide(ctx, nm, "search" if do_search else "sampling", S, B, W, fine_rec.scenarios, found)
        txt = search_statement(ctx, nm, found.details[nm], do_search, float(search_dt) if coarse else None,
                               verdict, found.peak[nm], found.sampled_peak[nm])
        found.statements[nm] = (found.statements.get(nm, "") + " " + txt).strip()
    found.seconds["search"] = time.perf_counter() - t0


def _decide(ctx: Context, nm: str, method: str, S_: np.ndarray, B_: np.ndarray, W_: np.ndarray,
            scenarios: list[dict], found: Findings) -> str:
    """The searched verdict of ``nm``: ``violated`` at a sample, else by the bounded peak."""
    lim = ctx.lims[nm]
    i = int(np.argmax(B_))
    pk, spk = float(B_[i]), float(S_.max())
    if spk > lim:
        i = int(np.argmax(S_))
        verdict = "violated"
    else:
        verdict = "no violation found" if pk <= lim else "not proved"
    found.decide(nm, method, verdict, pk, spk)
    found.worst[nm] = {"scenario": scenario_json(scenarios[i]), "time": float(W_[i])}
    return verdict

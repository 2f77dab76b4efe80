"""The searched and sampled parts of a certificate: seeded sampling, then a batched compass search.

The envelope is the unit cube of :class:`~cdmp.verification.scenarios.EnvelopeSpace`. Sampling
rolls out its neutral point, the corners of its position axes, ``samples`` seeded uniform points
and the envelope's extra samples. The compass (pattern) search starts from the
``search_starts`` worst distinct samples per limit and spends ``search_evals`` rollouts: every
``2k`` neighbour of every active start in one batch, steps ``0.25 -> 1/256``. When it ran at a
``search_dt`` coarser than ``dt``, the worst distinct scenarios are re-rolled at ``dt`` and only
those decide. The verdict is never ``"proved"``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .context import Context, Findings
from .rollouts import Roller
from .scenarios import EnvelopeSpace, extra_scenario, scenario_json, scenario_key
from .statements import search_statement

__all__ = ["search_part", "compass_search", "SearchRecord", "SEARCH_STEP", "SEARCH_STEP_MIN", "COARSE_DT"]

#: Initial and smallest step of the compass search, in unit-cube coordinates.
SEARCH_STEP = 0.25
SEARCH_STEP_MIN = 1.0 / 256
#: s, the smallest default ``search_dt`` (``max(dt, COARSE_DT)``).
COARSE_DT = 0.005


@dataclass
class SearchRecord:
    """Every rollout of one limit so far: sampled peaks, bounds, their times and scenarios."""

    sampled: list = field(default_factory=list)
    bound: list = field(default_factory=list)
    when: list = field(default_factory=list)
    scenarios: list = field(default_factory=list)

    def add(self, smp: np.ndarray, bnd: np.ndarray, when: np.ndarray, scenarios: list[dict]) -> None:
        self.sampled.append(smp)
        self.bound.append(bnd)
        self.when.append(when)
        self.scenarios += scenarios

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.concatenate(self.sampled), np.concatenate(self.bound), np.concatenate(self.when)


def _initial_points(ctx: Context, space: EnvelopeSpace) -> tuple[list, list[dict]]:
    """Unit-cube points (None for extra samples) and their scenarios, in rollout order."""
    o = ctx.opts
    rng = np.random.default_rng(o.seed)
    U = [space.neutral()]
    if space.k > 0:         # (a nominal envelope is one task)
        U += space.corner_points() + [rng.random(space.k) for _ in range(o.samples)]
    scen = [space.scenario(u) for u in U]
    for extra in ctx.env.samples:
        scen.append(extra_scenario(ctx.model, extra, ctx.k0, ctx.nom))
        U.append(None)
    return U, scen


def _starts(U: list, bnd: np.ndarray, n: int) -> list[int]:
    """Indices of the ``n`` worst distinct cube points (extra samples are not searched from)."""
    starts = []
    for i in [i for i in np.argsort(-bnd) if U[i] is not None]:
        if all(np.linalg.norm(U[i] - U[s]) > 1e-9 for s in starts):
            starts.append(i)
        if len(starts) >= n:
            break
    return starts


def _neighbours(X: list, h: list, active: list[int], k: int) -> tuple[list, list[int]]:
    """The compass neighbours (clipped to the cube, moved ones only) of the active points."""
    cand, owner = [], []
    for a in active:
        for d in range(k):
            for sgn in (1.0, -1.0):
                c = X[a].copy()
                c[d] = min(1.0, max(0.0, c[d] + sgn * h[a]))
                if abs(c[d] - X[a][d]) > 0:
                    cand.append(c)
                    owner.append(a)
    return cand, owner


def compass_search(space: EnvelopeSpace, roller: Roller, j: int, X: list, fX: list, budget: int,
                   found: SearchRecord) -> int:
    """Maximise the bound of limit column ``j`` from the points ``X`` (values ``fX``).

    Every rollout is recorded in ``found``; returns the number of rollouts spent (the last batch
    may overrun ``budget``).
    """
    h = [SEARCH_STEP] * len(X)
    n_eval = 0
    while n_eval < budget:
        active = [a for a in range(len(X)) if h[a] >= SEARCH_STEP_MIN]
        if not active:
            break
        cand, owner = _neighbours(X, h, active, space.k)
        if not cand:
            break
        csc = [space.scenario(c) for c in cand]
        cs, cb, cw = roller.run(csc)
        n_eval += len(cand)
        found.add(cs[:, j], cb[:, j], cw[:, j], csc)
        for a in active:
            mine = [q for q in range(len(cand)) if owner[q] == a]
            if not mine:
                h[a] /= 2
                continue
            best = max(mine, key=lambda q: cb[q, j])
            if cb[best, j] > fX[a] * (1 + 1e-9):
                X[a], fX[a] = cand[best], cb[best, j]
            else:
                h[a] /= 2
    return n_eval


def _recheck(found: SearchRecord, fine: Roller, j: int,
             recheck: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
    """Re-roll at the certified dt the worst distinct bounds and the 2 worst samples."""
    S_, B_, _ = found.arrays()
    sc = found.scenarios
    pick = []
    for q in np.argsort(-B_):
        if len(pick) >= max(1, recheck):
            break
        if all(not np.allclose(scenario_key(sc[q]), scenario_key(sc[r])) for r in pick):
            pick.append(int(q))
    for q in np.argsort(-S_)[:2]:
        if int(q) not in pick:
            pick.append(int(q))
    chosen = [sc[q] for q in pick]
    fs, fb, fw = fine.run(chosen)
    return fs[:, j], fb[:, j], fw[:, j], chosen


def search_part(ctx: Context, names: list[str], found: Findings) -> None:
    """Sample (and, unless ``method="sampling"``, search) the envelope for limits ``names``."""
    o = ctx.opts
    space = EnvelopeSpace(ctx.model, ctx.env, ctx.nom)
    t0 = time.perf_counter()
    U, scen = _initial_points(ctx, space)
    search_dt = max(o.dt, COARSE_DT) if o.search_dt is None else o.search_dt
    coarse = float(search_dt) != o.dt
    roller = ctx.roller(names, float(search_dt) if coarse else None)
    fine = ctx.roller(names) if coarse else None
    smp, bnd, when = roller.run(scen)
    found.seconds["sampling"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    do_search = o.method != "sampling" and space.k > 0 and o.search_evals > 0 and o.search_starts > 0
    for j, nm in enumerate(names):
        mine = SearchRecord()
        mine.add(smp[:, j], bnd[:, j], when[:, j], list(scen))
        found.details.setdefault(nm, {}).update(n_samples=len(scen), search_dt=float(search_dt))
        n_eval, n_starts = 0, 0
        if do_search:
            starts = _starts(U, bnd[:, j], o.search_starts)
            n_starts = len(starts)
            n_eval = compass_search(space, roller, j, [U[i].copy() for i in starts],
                                    [bnd[i, j] for i in starts], o.search_evals, mine)
        found.details[nm]["n_search_evals"] = n_eval
        S_, B_, W_ = mine.arrays()
        decisive = mine.scenarios
        if coarse:      # re-roll the worst distinct scenarios at dt: only these decide
            S_, B_, W_, decisive = _recheck(mine, fine, j, o.recheck)
            found.details[nm]["rechecked_at_dt"] = len(decisive)
        txt = search_statement(ctx, nm, len(scen), n_eval if do_search else None, n_starts,
                               (float(search_dt), len(decisive)) if coarse else None)
        found.statements[nm] = (found.statements.get(nm, "") + " " + txt).strip()
        _decide(ctx, nm, "search" if do_search else "sampling", S_, B_, W_, decisive, found)
    found.seconds["search"] = time.perf_counter() - t0


def _decide(ctx: Context, nm: str, method: str, S_: np.ndarray, B_: np.ndarray, W_: np.ndarray,
            scenarios: list[dict], found: Findings) -> None:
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

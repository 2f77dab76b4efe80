"""Batched rollouts of certification scenarios, reduced on the fly to sampled and bounded peaks.

A scenario is a dict with ``start_position`` (3,), ``goal_position`` (3,), ``time_scale``, and
optionally ``goal_orientation`` (4,), ``goal_velocity`` (3,) and ``tau`` (forces a constant
tau: ``adapt = 0``, ``kappa = tau / tau_d``). :class:`Roller` rolls them out with
:func:`~cdmp.verification.probe.batched_probe`, ``BATCH`` scenarios and ``CHUNK`` steps per
compiled call, and keeps per scenario and limit only the largest sample and the largest
inter-sample bound (see :func:`interval_bounds`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import SolverError
from ..model.primitive import CompositeDMP
from .probe import BOUND_CHAINS, batched_probe, probe_rows
from .scenarios import Nominal

__all__ = ["Roller", "PreparedScenario", "interval_bounds", "BATCH", "CHUNK"]

BATCH = 8            # scenarios per compiled call
DISTRIBUTE_MIN = 32  # with a Dask client, runs of at least this many scenarios are split over its workers
CHUNK = 128          # steps per compiled call


def interval_bounds(X: np.ndarray, y_row: int, d1_row: int, d2_row: int | None, valid: np.ndarray,
                    dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per scenario: the largest sample and the largest inter-sample bound of one quantity.

    Parameters
    ----------
    X : (n_rows, L, M) probe norms at ``L`` consecutive samples of ``M`` scenarios
    y_row, d1_row, d2_row : rows of ``|y|``, ``|y'|`` and ``|y''|`` (None: first order only)
    valid : (L, M) which samples belong to the scenario's horizon
    dt : s, the sample spacing

    Returns
    -------
    sampled (M,), bound (M,), k (M,) : the largest ``|y_k|``, the largest interval bound
    ``max(|y_k|, |y_k+1|) + min(h/2 (A + h/2 J), h^2/8 J)`` (first order: ``+ h/2 A``), and the
    sample index (0..L-1) of the larger end of the interval where that bound is largest.
    """
    M = X.shape[2]
    y = X[y_row]
    ys = np.where(valid, y, -np.inf).max(axis=0)
    pair = valid[1:] & valid[:-1]
    if pair.shape[0] == 0:
        B = np.where(valid, y, -np.inf)
        kk = np.argmax(B, axis=0)
        return ys, B[kk, np.arange(M)], kk
    ymax = np.maximum(y[1:], y[:-1])
    d1 = np.maximum(X[d1_row][1:], X[d1_row][:-1])
    if d2_row is None:          # first order: + h/2 max|y'|
        ex = 0.5 * dt * d1
    else:                       # min(first order, interpolation: + h^2/8 max|y''|)
        d2 = np.maximum(X[d2_row][1:], X[d2_row][:-1])
        ex = np.minimum(0.5 * dt * (d1 + 0.5 * dt * d2), 0.125 * dt * dt * d2)
    B = np.where(pair, ymax + ex, -np.inf)
    kk = np.argmax(B, axis=0)
    second = y[kk + 1, np.arange(M)] > y[kk, np.arange(M)]
    return ys, B[kk, np.arange(M)], kk + second


@dataclass
class PreparedScenario:
    """One scenario ready to roll: parameters, initial state, steps and goal motion."""

    P: np.ndarray
    s0: np.ndarray
    n: int
    g: np.ndarray
    qg: np.ndarray | None
    gd: np.ndarray
    tmove: float | None
    moving: bool
    U0: np.ndarray


_WORKER_ROLLERS: dict = {}     # per worker process: (model id, args) -> Roller (its compiled probe)


def _remote_run(model: CompositeDMP, args: tuple, scenarios: list[dict]):
    """One chunk of a distributed :meth:`Roller.run`, on a Dask worker."""
    key = (id(model), args[0], args[1], args[2], args[3])
    r = _WORKER_ROLLERS.get(key)
    if r is None:
        if len(_WORKER_ROLLERS) > 8:
            _WORKER_ROLLERS.clear()
        r = _WORKER_ROLLERS[key] = Roller(model, *args)
    return r.run(scenarios)


class Roller:
    """Rolls out many scenarios in compiled batches and reduces them on the fly.

    Parameters
    ----------
    model : CompositeDMP
    dt : s, the RK4 step
    horizon : each scenario runs over ``[0, horizon * tau_0]`` plus the goal's motion time
    goal_motion_duration : s the goal moves (None: ``kappa tau_d``)
    limit_names : the limits to reduce, keys of :data:`~cdmp.verification.probe.BOUND_CHAINS`
    nominal : the nominal task (``start_orientation`` and ``goal_orientation`` are used)

    Attributes
    ----------
    count : scenarios rolled out so far
    """

    def __init__(self, model: CompositeDMP, dt: float, horizon: float, goal_motion_duration: float | None,
                 limit_names: Sequence[str], nominal: Nominal, client=None) -> None:
        self.model = model
        self.client, self._remote = client, None
        self._args = (dt, horizon, goal_motion_duration, tuple(limit_names), nominal)
        self.nom = nominal
        self.st = model.structure
        self.dt = float(dt)
        self.horizon = float(horizon)
        self.gmd = goal_motion_duration
        self.names = list(limit_names)
        angular = bool(any(n.startswith("angular") for n in self.names) and self.st.orientation)
        self.fn = batched_probe(self.st, BATCH, CHUNK, angular)
        self.init = model.compiled("init_state")
        rows = probe_rows(angular)
        self.chains = [tuple(None if r is None else rows.index(r) for r in BOUND_CHAINS[nm]) for nm in self.names]
        self.count = 0

    def prepare(self, sc: dict) -> PreparedScenario:
        """Parameters, initial state (at rest), number of steps and goal motion of scenario ``sc``."""
        m, st = self.model, self.st
        ori = m.has_orientation
        p0 = np.asarray(sc["start_position"], float)
        g = np.asarray(sc["goal_position"], float)
        k = float(sc.get("time_scale", 1.0))
        gd = np.asarray(sc.get("goal_velocity", np.zeros(3)), float)
        moving = bool(np.any(gd != 0))
        qg = np.asarray(sc.get("goal_orientation", self.nom.goal_orientation), float) if ori else None
        q0 = self.nom.start_orientation
        P = m.param_vector(p0, q0, k)
        if sc.get("tau") is not None:
            P[st.params.index("kappa")] = float(sc["tau"]) / m.tau_d
            P[st.params.index("adapt")] = 0.0
        tmove = None
        if moving:
            tmove = k * m.tau_d if self.gmd is None else float(self.gmd)
        U0 = m.goal_sequence(np.zeros(1), g, qg, gd, np.zeros(3) if ori else None, tmove, self.dt)
        pose = st.pose.pack(position=p0, orientation=q0) if ori else st.pose.pack(position=p0)
        (s0,) = self._call(self.init, pose, np.zeros(st.twist.size), U0[:, 0], P)
        s0 = s0.ravel()
        tau0 = float(s0[st.state.index("tau")])
        T = self.horizon * tau0 + (tmove if moving else 0.0)
        n = int(math.ceil(T / self.dt - 1e-9)) + 1
        return PreparedScenario(P=P, s0=s0, n=n, g=g, qg=qg, gd=gd, tmove=tmove, moving=moving, U0=U0[:, 0])

    def run(self, scenarios: list[dict]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per scenario and limit: sampled peak, bounded peak and the time of the bounded peak.

        Returns
        -------
        sampled (n, L), bound (n, L), when (n, L) : SI units; ``when`` in s.

        Raises
        ------
        SolverError : the compiled rollout failed to evaluate.
        """
        n, nL = len(scenarios), len(self.names)
        if self.client is not None and n >= DISTRIBUTE_MIN:
            return self._run_distributed(scenarios)
        sampled = np.full((n, nL), -np.inf)
        bound = np.full((n, nL), -np.inf)
        when = np.zeros((n, nL))
        preps = [self.prepare(sc) for sc in scenarios]
        # batch scenarios of similar length together: a batch runs as long as its longest one
        order = sorted(range(n), key=lambda i: -preps[i].n)
        for b0 in range(0, n, BATCH):
            idx = order[b0:b0 + BATCH]
            self._run_batch([preps[i] for i in idx], idx, sampled, bound, when)
            self.count += len(idx)
        return sampled, bound, when

    def _run_distributed(self, scenarios: list[dict]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`run` with the scenarios split into chunks of whole batches over the Dask client's
        workers. Every scenario's rollout is independent of the others in its batch, so the rows
        are the serial ones and the certificate is the serial certificate."""
        n = len(scenarios)
        workers = max(1, len(self.client.scheduler_info().get("workers", {})))
        per = max(BATCH, -(-n // (2 * workers) // BATCH) * BATCH)
        if self._remote is None:     # the model, sent once per Roller (a fresh key: no stale copy)
            self._remote = self.client.scatter(self.model, broadcast=True, hash=False)
        futures = [self.client.submit(_remote_run, self._remote, self._args, scenarios[a:a + per], pure=False)
                   for a in range(0, n, per)]
        parts = self.client.gather(futures)
        self.count += n
        return tuple(np.concatenate([p[i] for p in parts], axis=0) for i in range(3))

    # ---- steps of run() ---------------------------------------------------------------------
    def _run_batch(self, preps, idx, sampled, bound, when) -> None:
        """Roll one batch chunk by chunk and fold each chunk's peaks into the outputs (rows ``idx``)."""
        st, M, K, dt = self.st, BATCH, CHUNK, self.dt
        while len(preps) < M:
            preps.append(preps[-1])
        S = np.asfortranarray(np.stack([p.s0 for p in preps], axis=1))
        Pb = np.asfortranarray(np.stack([p.P for p in preps], axis=1))
        nsteps = np.array([p.n for p in preps])
        U3 = np.empty((st.n_goal, K, M))
        for m, p in enumerate(preps):
            if not p.moving:
                U3[:, :, m] = p.U0[:, None]
        prev = None
        goals = self._moving_goal_inputs(preps, int(math.ceil(nsteps.max() / K)) * K)
        for a in range(0, int(nsteps.max()), K):
            for m, U in goals.items():
                U3[:, :, m] = U[:, a:a + K]
            Sout, Qc = self._call(self.fn, S, U3.reshape(st.n_goal, K * M), dt, Pb)
            S = np.asfortranarray(Sout[:, (K - 1) * M:])
            X = np.asarray(Qc).reshape(-1, K, M)
            X = np.where(np.isfinite(X), X, np.inf)
            sidx = a + np.arange(K)
            if prev is not None:        # the interval across the chunk boundary
                X = np.concatenate([prev[:, None, :], X], axis=1)
                sidx = np.concatenate([[a - 1], sidx])
            prev = X[:, -1, :].copy()
            valid = sidx[:, None] < nsteps[None, :]
            for j, (r0, r1, r2) in enumerate(self.chains):
                ys, bmax, kk = interval_bounds(X, r0, r1, r2, valid, dt)
                tk = sidx[kk] * dt
                for m, i in enumerate(idx):
                    sampled[i, j] = max(sampled[i, j], ys[m])
                    if bmax[m] > bound[i, j]:
                        bound[i, j] = bmax[m]
                        when[i, j] = tk[m]

    def _moving_goal_inputs(self, preps, n: int) -> dict[int, np.ndarray]:
        """Goal inputs ``(n_goal, n)`` of steps ``0 .. n - 1`` of each batch column whose goal moves."""
        t = np.arange(n) * self.dt
        out, done = {}, {}
        for m, p in enumerate(preps):
            if p.moving:
                if id(p) not in done:
                    done[id(p)] = self.model.goal_sequence(t, p.g, p.qg, p.gd, np.zeros(3) if p.qg is not None
                                                           else None, p.tmove, self.dt)
                out[m] = done[id(p)]
        return out

    @staticmethod
    def _call(fn, *args):
        try:
            return fn(*args)
        except (FloatingPointError, ValueError) as e:
            raise SolverError(f"certification rollout failed ({e}); check the model and the envelope "
                              "for non-finite values, or set CDMP_NO_COMPILE=1 to use interpreted code",
                              status="evaluation_failed") from e

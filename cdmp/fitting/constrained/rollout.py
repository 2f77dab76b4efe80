"""The grid rollout of one scenario as an exact affine function of the weights.

With the structure :func:`~cdmp.fitting.constrained.structure.affine_structure` proves, the
state at every grid sample is ``s_k(W) = s_k(W0) + A_k (W - W0)`` with the sensitivities
``A_{k+1} = M_k A_k + B_k`` from the step Jacobians ``M_k = ds'/ds``, ``B_k = ds'/dW``: one
compiled mapped CasADi evaluation per :data:`~cdmp.model.primitive.CHUNK` steps and a NumPy
recursion.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ...errors import InvalidInputError
from ...model.layout import Layout, Structure
from ...model.primitive import CHUNK, CompositeDMP
from ...model.trajectory import Trajectory
from .scenarios import LIMIT_OUTPUTS, goal_motion, on_grid, rollout_duration, rollout_kwargs, scenario_inputs
from .structure import (
    ORIENTATION_STATE,
    POSITION_OUTPUTS,
    part_jacobians_chunk,
    rows,
    sensitive_rows,
    sub_layout,
    weight_layout,
)

__all__ = ["AffineRollout", "affine_rollout", "affine_rollouts", "grid_peaks", "goal_inputs", "task_duration",
           "PrefixRolls", "dense_rollout"]


@dataclass
class AffineRollout:
    """The grid rollout of one scenario as an exact affine function of the weights.

    Attributes
    ----------
    scenario : dict; t : (K,) s, grid times; dt : s
    U : (n_goal, K) goal inputs; P : (n_P,) parameter vector at the base weights ``W0``
    w0 : (6N,) or (3N,) base weights ``W0 = [w_p; w_o]`` (axis-major; :func:`weight_layout`)
    S0, Y0 : (n_state, K), (n_out, K) states and outputs at ``W0``
    Gp : (K, 9, 3N) d[position; velocity; acceleration]/dw_p at every sample (rows: :attr:`gp`)
    Ao : (K, 6, 3N) d[e_o; z_o]/dw_o at every sample (rows: :attr:`ao`; None without orientation)
    structure : the model's :class:`~cdmp.model.layout.Structure` (the layouts of all of these)
    """

    scenario: dict
    t: np.ndarray
    dt: float
    U: np.ndarray
    P: np.ndarray
    w0: np.ndarray
    S0: np.ndarray
    Y0: np.ndarray
    Gp: np.ndarray
    Ao: np.ndarray | None
    structure: Structure

    @property
    def K(self) -> int:
        """Number of grid samples."""
        return self.t.size

    @property
    def gp(self) -> Layout:
        """Layout of the rows (axis 1) of :attr:`Gp`: position, velocity, acceleration."""
        return sub_layout(self.structure.output, POSITION_OUTPUTS)

    @property
    def ao(self) -> Layout:
        """Layout of the rows (axis 1) of :attr:`Ao`: e_o, z_o."""
        return sub_layout(self.structure.state, ORIENTATION_STATE)

    @property
    def weights(self) -> Layout:
        """Layout of :attr:`w0` (and of the weight columns of the sensitivities)."""
        return weight_layout(self.structure)

    def position_outputs(self, w_p: ArrayLike) -> np.ndarray:
        """(K, 9) ``[p, p', p'']`` (columns: :attr:`gp`) at weights ``w_p`` (3N,)."""
        base = self.Y0[rows(self.structure.output, POSITION_OUTPUTS)].T
        return base + self.Gp @ (np.asarray(w_p, float) - self.w0[self.weights["w_p"]])


def affine_rollout(model: CompositeDMP, scen: dict, dt: float, horizon: float) -> AffineRollout:
    """Grid rollout of ``scen`` over ``horizon * tau`` seconds (plus the goal's motion time) as an
    affine map of the weights (:func:`affine_rollouts` of one scenario)."""
    return affine_rollouts(model, [scen], dt, horizon)[0]


def affine_rollouts(model: CompositeDMP, scens: list[dict], dt: float, horizon: float) -> list[AffineRollout]:
    """:func:`affine_rollout` of every scenario of ``scens``, the sensitivity recursions of all
    of them batched.

    Uses the symbolic step: the states at ``W0`` from the compiled rollout, the step
    Jacobians from one mapped CasADi call per chunk and scenario, the sensitivities by
    ``A_{k+1} = M_k A_k + B_k`` for all scenarios at once, restricted to the state rows that
    depend on each part's weights (:func:`sensitive_rows`: the other rows of ``A`` are zero).
    """
    st = model.structure
    w0 = np.concatenate([model.weights_position.ravel()]
                        + ([model.weights_orientation.ravel()] if st.orientation else []))
    tasks = []
    for scen in scens:
        scen = on_grid(model, scen, dt)
        P, s0, t, U = _grid_task(model, scen, dt, horizon)
        Y, _, S = model.roll(s0, U, dt, P, states=True)
        tasks.append((dict(scen), t, U, P, S, Y))
    Gp, Ao = _sensitivities(st, [(S, U, P) for _, _, U, P, S, _ in tasks], dt)
    return [AffineRollout(scen, t, float(dt), U, P, w0, S, Y, g, a, st)
            for (scen, t, U, P, S, Y), g, a in zip(tasks, Gp, Ao)]


def grid_peaks(model: CompositeDMP, scen: dict, dt: float, horizon: float, names: list[str],
               norm: str = "euclidean", cache: PrefixRolls | None = None) -> dict:
    """Sampled peaks of the limits ``names`` on the rollout of ``scen`` at spacing ``dt`` over
    :func:`task_duration` (the grid task of :func:`affine_rollout`, from the compiled rollout
    without building a trajectory): ``{limit name: peak}`` of ``|y|`` (``"box"``: of ``max_i |y_i|``;
    ``inf`` for a rollout that diverged). ``cache``: continue an earlier rollout of the same
    task's identical beginning (:class:`PrefixRolls`; the same numbers, fewer steps)."""
    P, s0, _, U = _grid_task(model, scen, dt, horizon, None if cache is None else cache.params)
    O = model.structure.output
    have = [name for name in names if LIMIT_OUTPUTS[name] in O]
    idx = np.concatenate([np.arange(O.size)[O[LIMIT_OUTPUTS[name]]] for name in have]) if have else np.zeros(0, int)
    n3 = [O.length(LIMIT_OUTPUTS[name]) for name in have]

    def peaks(Y):                                        # (per chunk with a cache)
        if not have:
            return np.zeros(0)
        y = Y[idx]                                       # every bounded output, 3 rows each
        if norm != "euclidean":
            return np.abs(y).reshape(len(have), n3[0], -1).max(axis=(1, 2))
        y = y * y
        return np.sqrt(y.reshape(len(have), n3[0], -1).sum(axis=1).max(axis=1))   # (sqrt is monotone)
    pk = peaks(model.roll(s0, U, dt, P)[0]) if cache is None else cache.summary(model, s0, U, dt, P, peaks)
    return {name: float(v) if np.isfinite(v) else np.inf    # (diverged: the worst, for the dense look)
            for name, v in zip(have, pk)}


class PrefixRolls:
    """Compiled rollouts that continue an earlier rollout with the same beginning.

    Two tasks that differ only in when the goal stops (the goal-motion coordinate of the
    envelope check, the derived scenarios moving for ``kappa tau_d`` and for ``horizon kappa
    tau_d``) have the same parameters, initial state and goal inputs up to the earlier stop,
    hence the same compiled chunks (:data:`~cdmp.model.primitive.CHUNK` steps each, the same
    calls on the same inputs as :meth:`CompositeDMP.roll`: bit for bit the same numbers). A new
    rollout starts at the first chunk whose inputs differ from those of the most similar of the
    last ``size`` rollouts kept. :meth:`summary` keeps a per-chunk summary (peaks), :meth:`roll`
    the outputs. ``steps`` / ``reused``: steps asked for and steps taken from earlier rollouts.
    """

    def __init__(self, size: int = 64) -> None:
        self.size = int(size)
        self._kept: OrderedDict = OrderedDict()         # key -> list of [U, chunk start states, parts]
        self.steps = self.reused = self._n = 0
        self.params: dict = {}       # parameter vectors by model, start pose and time scale

    def _run(self, model: CompositeDMP, s0, U: np.ndarray, dt: float, P, part):
        n = U.shape[1]
        n_chunks = -(-n // CHUNK)
        P = np.ascontiguousarray(P, dtype=float)
        s0 = np.array(s0, dtype=float).ravel()
        key = (P.tobytes(), s0.tobytes(), float(dt), U[:, 0].tobytes())
        entries = self._kept.get(key, [])
        start, base = 0, None
        for e in entries:
            m = min(n, e[0].shape[1])
            d = np.flatnonzero((U[:, :m] != e[0][:, :m]).any(axis=0))
            c = n_chunks if (d.size == 0 and n == e[0].shape[1]) else (m if d.size == 0 else int(d[0])) // CHUNK
            if c > start:
                start, base = c, e
        st = model.structure
        X = np.empty((n_chunks + 1, st.n_state))
        parts = [None] * n_chunks
        if base is not None:
            X[:start + 1] = base[1][:start + 1]
            parts[:start] = base[2][:start]
        else:
            X[0] = s0
        roll = model.compiled("roll")
        dtv = np.array([float(dt)])
        Ub = np.empty((st.n_goal, CHUNK), order="F")
        Sn = np.empty((st.n_state, CHUNK), order="F")
        for c in range(start, n_chunks):
            a, b = c * CHUNK, min(n, (c + 1) * CHUNK)
            Ub[:, :b - a] = U[:, a:b]
            Ub[:, b - a:] = U[:, -1:]
            Y = np.empty((st.n_out, CHUNK), order="F")
            roll.call_into((X[c], Ub, dtv, P), (Sn, Y))
            X[c + 1] = Sn[:, CHUNK - 1]
            parts[c] = part(Y[:, :b - a])
        self.steps += n
        self.reused += min(n, start * CHUNK)
        if base is None or start < n_chunks:
            entries = self._kept.pop(key, entries)
            entries.append([U, X, parts])
            self._kept[key] = entries
            self._n += 1
            while self._n > self.size:
                k0 = next(iter(self._kept))
                self._kept[k0].pop(0)
                self._n -= 1
                if not self._kept[k0]:
                    del self._kept[k0]
        return parts

    def summary(self, model: CompositeDMP, s0, U: np.ndarray, dt: float, P, peaks) -> np.ndarray:
        """Elementwise maximum over the chunks of ``peaks(Y_chunk)`` (a vector per chunk, the same
        function for every call of this cache) for the rollout of :meth:`CompositeDMP.roll`."""
        return np.max(self._run(model, s0, U, dt, P, peaks), axis=0)

    def roll(self, model: CompositeDMP, s0, U: np.ndarray, dt: float, P) -> np.ndarray:
        """The outputs ``Y`` (n_out, T) of :meth:`CompositeDMP.roll` (the same numbers)."""
        return np.concatenate(self._run(model, s0, U, dt, P, lambda y: y), axis=1)


def dense_rollout(model: CompositeDMP, scen: dict, duration: float, dt: float,
                  cache: PrefixRolls | None = None) -> Trajectory:
    """``model.rollout(duration=duration, dt=dt, **rollout_kwargs(model, scen))``, the same
    numbers; with ``cache`` (:meth:`PrefixRolls.roll`) continuing an earlier rollout of the
    same beginning."""
    kw = rollout_kwargs(model, scen)
    if cache is None:
        return model.rollout(duration=duration, dt=dt, **kw)
    t, P, U, s0 = model.rollout_task(duration=duration, dt=dt, **kw)      # validated as rollout does
    Y = cache.roll(model, s0, U, dt, P)
    if not np.isfinite(Y).all():
        raise InvalidInputError("the rollout diverged (non-finite values); check dt and the gains")
    return model._trajectory(t, Y, U)


def task_duration(model: CompositeDMP, scen: dict, horizon: float) -> float:
    """s the scenario ``scen`` is constrained and verified over (:func:`rollout_duration` with
    the scenario's initial ``tau``)."""
    return rollout_duration(model, scen, _initial(model, scen, 1.0)[2], horizon)


def goal_inputs(model: CompositeDMP, t: np.ndarray, g: np.ndarray, qg: np.ndarray | None, gd: np.ndarray,
                T: float | None, dt: float) -> np.ndarray:
    """:meth:`CompositeDMP.goal_sequence` for a goal moving at ``gd`` for ``T`` s (None: still)
    without rotating: the still goal's constant columns from the model, then the position and
    velocity rows as ``goal_sequence`` sets them (it also rotates the orientation rows by a zero
    angular velocity, sample by sample; tested equal)."""
    z = np.zeros(3)
    U = model.goal_sequence(t, g, qg, z, z if model.structure.orientation else None, None, dt)
    if T is not None:
        G = model.structure.goal
        U[G["position"]] = g[:, None] + gd[:, None] * np.minimum(t, float(T))
        U[G["velocity"]] = gd[:, None] * np.clip((float(T) - t) / dt, 0.0, 1.0)
    return U


def _initial(model, scen, dt, inputs=None, memo=None):
    """Parameters, initial state (at rest) and initial tau of the scenario's task (``memo``: a
    dict that keeps the parameter vectors of one model by start pose and time scale)."""
    st = model.structure
    p0, g, q0, qg, k = scenario_inputs(model, scen) if inputs is None else inputs
    gd, T = goal_motion(model, scen)
    if memo is None:
        P = model.param_vector(p0, q0, k)
    else:
        key = (id(model), p0.tobytes(), None if q0 is None else q0.tobytes(), float(k))
        if key not in memo or memo[key][0] is not model:
            memo[key] = (model, model.param_vector(p0, q0, k))
        P = memo[key][1]
    pose0 = st.pose.pack(position=p0, orientation=q0) if st.orientation else st.pose.pack(position=p0)
    u0 = goal_inputs(model, np.zeros(1), g, qg, gd, T, dt)[:, 0]          # the goal input at t = 0
    s0 = np.empty(st.n_state)
    model.compiled("init_state").call_into((np.ascontiguousarray(pose0, dtype=float), np.zeros(st.twist.size),
                                            u0, P), (s0,))
    return P, s0, float(s0[st.state.index("tau")])


def _grid_task(model, scen, dt, horizon, memo=None):
    """Parameters, initial state, grid times and goal inputs of the scenario's grid rollout
    (``horizon * tau_0`` plus the goal's motion time, :func:`rollout_duration`)."""
    inputs = scenario_inputs(model, scen)
    P, s0, tau0 = _initial(model, scen, dt, inputs, memo)
    gd, T = goal_motion(model, scen)
    K = int(math.ceil(rollout_duration(model, scen, tau0, horizon) / dt - 1e-9)) + 1
    t = np.arange(K) * dt
    return P, s0, t, goal_inputs(model, t, inputs[1], inputs[3], gd, T, dt)


def _chunk_jacobians(jac, S, U, P, dt, a, shapes):
    """:func:`~cdmp.fitting.constrained.structure.part_jacobians` at grid states ``a .. a +
    CHUNK - 1`` (the last column repeated past the end), each as ``(CHUNK, rows, cols)``."""
    K = S.shape[1]
    b = min(a + CHUNK, K)
    Sc, Uc = S[:, a:b], U[:, a:b]
    if b - a < CHUNK:
        pad = CHUNK - (b - a)
        Sc = np.concatenate([Sc, np.repeat(Sc[:, -1:], pad, axis=1)], axis=1)
        Uc = np.concatenate([Uc, np.repeat(Uc[:, -1:], pad, axis=1)], axis=1)
    return [v.reshape((r, c, CHUNK), order="F").transpose(2, 0, 1) for v, (r, c) in zip(jac(Sc, Uc, dt, P), shapes)]


def _sensitivities(st, tasks, dt):
    """Per task ``(S, U, P)``: ``Gp[k] = d[p; p'; p'']/dw_p`` and ``Ao[k] = d[e_o; z_o]/dw_o`` by
    ``A_{k+1} = M_k A_k + B_k`` on the rows :func:`sensitive_rows` (the others are zero), the
    tasks batched chunk by chunk."""
    W = weight_layout(st)
    jac = part_jacobians_chunk(st)
    R = sensitive_rows(st)
    n_yp = len(sub_layout(st.output, POSITION_OUTPUTS))
    n_p, Rp = W.length("w_p"), R["w_p"]
    shapes = [(len(Rp), len(Rp)), (len(Rp), n_p), (n_yp, len(Rp)), (n_yp, n_p)]
    Ks = [S.shape[1] for S, _, _ in tasks]
    Gp = [np.zeros((K, n_yp, n_p)) for K in Ks]
    Ao = [None] * len(tasks)
    A = {"w_p": np.zeros((len(tasks), len(Rp), n_p))}
    if st.orientation:
        Ro, n_o = R["w_o"], W.length("w_o")
        so = np.arange(st.n_state)[rows(st.state, ORIENTATION_STATE)]
        o_at = [(q, Ro.index(int(r))) for q, r in enumerate(so) if int(r) in Ro]
        shapes += [(len(Ro), len(Ro)), (len(Ro), n_o)]
        Ao = [np.zeros((K, so.size, n_o)) for K in Ks]
        A["w_o"] = np.zeros((len(tasks), len(Ro), n_o))
    for a in range(0, max(Ks), CHUNK):
        live = [i for i, K in enumerate(Ks) if K > a]
        J = [_chunk_jacobians(jac, *tasks[i], dt, a, shapes) for i in live]
        n = min(CHUNK, max(Ks) - a)
        blocks = [np.ascontiguousarray(np.stack([j[q] for j in J], axis=1)) for q in range(len(shapes))]
        Mp, Bp, Cp, Dp = blocks[:4]
        Ap = A["w_p"][live]
        G = np.empty((n, len(live), n_yp, n_p))
        for k in range(n):
            G[k] = Cp[k] @ Ap + Dp[k]
            Ap = Mp[k] @ Ap + Bp[k]
        A["w_p"][live] = Ap
        if st.orientation:
            Mo, Bo = blocks[4:]
            Ax = A["w_o"][live]
            H = np.empty((n, len(live)) + Ax.shape[1:])
            for k in range(n):
                H[k] = Ax
                Ax = Mo[k] @ Ax + Bo[k]
            A["w_o"][live] = Ax
        for m, i in enumerate(live):
            e = min(n, Ks[i] - a)
            Gp[i][a:a + e] = G[:e, m]
            if st.orientation:
                for q, r in o_at:
                    Ao[i][a:a + e, q] = H[:e, m, r]
    return Gp, Ao

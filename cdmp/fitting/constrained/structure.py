"""What the symbolic RK4 step proves about its dependence on the weights, and its Jacobians.

:func:`affine_structure` reads the structural dependencies of the model's own symbolic
``step`` (:mod:`cdmp.model.symbolic`): phase and tau do not depend on the weights or the DMP
errors, the state update is affine in ``[e, z, W]``, position and orientation are decoupled.
:func:`step_jacobians` gives ``M = ds'/ds``, ``B = ds'/dW``, ``C = dy/ds``, ``D = dy/dW`` of
the same step, from which :mod:`~cdmp.fitting.constrained.rollout` builds the exact affine
rollout. ``W = [w_p; w_o]`` is laid out by :func:`weight_layout`.

Every index into the state, outputs and parameters goes through the layouts of
:class:`~cdmp.model.layout.Structure`; :func:`rows` turns a group of entries into indices.
"""

from __future__ import annotations

from collections.abc import Iterable
from functools import lru_cache

import casadi as ca
import numpy as np

from ...model.compiled import CompiledFunction, compile_function
from ...model.layout import Layout, Structure
from ...model.primitive import CHUNK
from ...model.symbolic import build

__all__ = ["POSITION_STATE", "ORIENTATION_STATE", "CLOCK_STATE", "POSITION_OUTPUTS", "ORIENTATION_OUTPUTS",
           "WEIGHTS", "rows", "complement", "weight_layout", "sub_layout", "step_symbols", "weights_of",
           "affine_structure", "step_jacobians", "step_jacobians_chunk", "sensitive_rows", "part_jacobians",
           "part_jacobians_chunk"]

#: State entries of each part, and of the clock (phase and tau).
POSITION_STATE = ("e_p", "z_p")
ORIENTATION_STATE = ("e_o", "z_o")
CLOCK_STATE = ("x", "tau")
#: Output entries of each part.
POSITION_OUTPUTS = ("position", "velocity", "acceleration")
ORIENTATION_OUTPUTS = ("orientation", "angular_velocity", "angular_acceleration")
#: Parameter entries the constrained fit changes, in the order of ``W``.
WEIGHTS = ("w_p", "w_o")


def rows(layout: Layout, names: Iterable[str]) -> slice | list[int]:
    """Indices of the entries ``names`` of ``layout``, in that order: a ``slice`` when they
    are consecutive (views, not copies), else a list of ints."""
    idx = [i for n in names for i in range(*layout.span(n))]
    if not idx:
        return slice(0, 0)
    if idx == list(range(idx[0], idx[-1] + 1)):
        return slice(idx[0], idx[-1] + 1)
    return idx


def complement(layout: Layout, names: Iterable[str]) -> slice | list[int]:
    """Indices of every entry of ``layout`` except ``names`` (as :func:`rows`)."""
    return rows(layout, [n for n in layout if n not in names])


def sub_layout(layout: Layout, names: Iterable[str]) -> Layout:
    """A :class:`Layout` of the entries ``names`` of ``layout`` stacked in that order (e.g.
    the rows of a sensitivity array that holds only those entries)."""
    return Layout([(n, layout.length(n)) for n in names])


@lru_cache(maxsize=32)
def weight_layout(st: Structure) -> Layout:
    """Layout of ``W = [w_p; w_o]`` ((3N,) or (6N,); position-only models: ``w_p`` only)."""
    return sub_layout(st.params, [k for k in WEIGHTS if k in st.params])


def step_symbols(st: Structure) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """Fresh symbols ``(s, u, dt, P)`` of one step of structure ``st``."""
    return (ca.SX.sym("s", st.n_state), ca.SX.sym("u", st.n_goal), ca.SX.sym("dt"),
            ca.SX.sym("P", st.params.size))


def weights_of(st: Structure, P: ca.SX) -> ca.SX:
    """``W = [w_p; w_o]`` as part of the parameter vector (symbol) ``P``."""
    return ca.vertcat(*(P[st.params[k]] for k in weight_layout(st)))


@lru_cache(maxsize=16)
def affine_structure(st: Structure) -> dict:
    """What the symbolic RK4 step proves about the dependence on the weights.

    Returns
    -------
    dict of bools: ``phase_tau_free`` (x and tau do not depend on ``e, z, W``),
    ``state_affine`` (the state update is affine in ``[e, z, W]``), ``decoupled`` (position
    states/outputs do not depend on orientation states/weights and vice versa),
    ``position_affine`` (position outputs affine: the position part is a QP),
    ``orientation_affine`` (orientation outputs affine; False: the orientation part is an NLP),
    ``init_free`` (the initial state does not depend on the weights).
    """
    sym = build(st)
    S, O, L = st.state, st.output, st.params
    s, u, dt, P = step_symbols(st)
    s_next, y = sym.step(s, u, dt, P)
    zp = ca.vertcat(s[rows(S, POSITION_STATE)], P[L["w_p"]])
    yp = y[rows(O, POSITION_OUTPUTS)]
    zo = ca.vertcat(s[rows(S, ORIENTATION_STATE)], P[L["w_o"]]) if st.orientation else None
    z = zp if zo is None else ca.vertcat(zp, zo)

    def affine(expr):
        return not ca.depends_on(ca.jacobian(expr, z), z)

    clock = ca.vertcat(s_next[rows(S, CLOCK_STATE)], y[O.index("tau")], y[O.index("phase")])
    info = {"phase_tau_free": not ca.depends_on(clock, z),
            "state_affine": affine(s_next[complement(S, CLOCK_STATE)]),
            "position_affine": affine(yp)}
    if st.orientation:
        yo = y[rows(O, ORIENTATION_OUTPUTS)]
        info["decoupled"] = (not ca.depends_on(ca.vertcat(s_next[rows(S, POSITION_STATE)], yp), zo)
                             and not ca.depends_on(ca.vertcat(s_next[rows(S, ORIENTATION_STATE)], yo), zp))
        info["orientation_affine"] = affine(yo)
    else:
        info["decoupled"] = True
        info["orientation_affine"] = True
    pose = ca.SX.sym("pose", st.pose.size)
    twist = ca.SX.sym("twist", st.twist.size)
    info["init_free"] = not ca.depends_on(sym.init_state(pose, twist, u, P), weights_of(st, P))
    return info


@lru_cache(maxsize=16)
def step_jacobians(st: Structure) -> ca.Function:
    """``(s, u, dt, P) -> (M = ds'/ds, B = ds'/dW, C = dy/ds, D = dy/dW)``, dense, with the
    columns of ``B`` and ``D`` in the order of :func:`weight_layout`."""
    sym = build(st)
    L = st.params
    s, u, dt, P = step_symbols(st)
    s_next, y = sym.step(s, u, dt, P)

    def d_dW(expr):
        J = ca.jacobian(expr, P)
        return ca.densify(ca.horzcat(*(J[:, L[k]] for k in weight_layout(st))))
    return ca.Function("cdmp_step_jac", [s, u, dt, P],
                       [ca.densify(ca.jacobian(s_next, s)), d_dW(s_next),
                        ca.densify(ca.jacobian(y, s)), d_dW(y)])


@lru_cache(maxsize=16)
def step_jacobians_chunk(st: Structure) -> CompiledFunction:
    """:func:`step_jacobians` mapped over :data:`~cdmp.model.primitive.CHUNK` steps (one
    ``P`` and ``dt``), compiled and cached on disk."""
    return compile_function(step_jacobians(st).map("cdmp_step_jac_map", "serial", CHUNK, [2, 3], []))


@lru_cache(maxsize=16)
def sensitive_rows(st: Structure) -> dict[str, list[int]]:
    """Per weight part (``"w_p"``, ``"w_o"``): the state rows whose sensitivity to those weights
    can be nonzero, from the structural sparsity of the symbolic step (the rows ``ds'/dW`` reaches,
    closed under ``ds'/ds``; the sensitivities of the other rows are identically zero)."""
    s, u, dt, P = step_symbols(st)
    s_next, _ = build(st).step(s, u, dt, P)
    Ms = np.array(ca.DM(ca.jacobian(s_next, s).sparsity(), 1).full()) != 0
    out = {}
    for part in weight_layout(st):
        Bs = np.array(ca.DM(ca.jacobian(s_next, P[st.params[part]]).sparsity(), 1).full()) != 0
        R = set(np.flatnonzero(Bs.any(axis=1)).tolist())
        while R:
            more = set(np.flatnonzero(Ms[:, sorted(R)].any(axis=1)).tolist()) - R
            if not more:
                break
            R |= more
        out[part] = sorted(R)
    return out


@lru_cache(maxsize=16)
def part_jacobians(st: Structure) -> ca.Function:
    """The blocks of :func:`step_jacobians` the sensitivity recursion needs, per weight part
    (rows :func:`sensitive_rows`): ``(s, u, dt, P) -> (Mp, Bp, Cp, Dp[, Mo, Bo])`` with
    ``Mp = ds'[Rp]/ds[Rp]``, ``Bp = ds'[Rp]/dw_p``, ``Cp = dy_p/ds[Rp]``, ``Dp = dy_p/dw_p``
    (``y_p`` the position outputs), ``Mo = ds'[Ro]/ds[Ro]``, ``Bo = ds'[Ro]/dw_o``."""
    sym = build(st)
    L = st.params
    s, u, dt, P = step_symbols(st)
    s_next, y = sym.step(s, u, dt, P)
    R = sensitive_rows(st)
    yp = y[rows(st.output, POSITION_OUTPUTS)]
    d = lambda e, v: ca.densify(ca.jacobian(e, v))  # noqa: E731
    n_p = ca.vertcat(*(s_next[i] for i in R["w_p"]))
    out = [d(n_p, s)[:, R["w_p"]], d(n_p, P[L["w_p"]]), d(yp, s)[:, R["w_p"]], d(yp, P[L["w_p"]])]
    if st.orientation:
        no = ca.vertcat(*(s_next[i] for i in R["w_o"]))
        out += [d(no, s)[:, R["w_o"]], d(no, P[L["w_o"]])]
    return ca.Function("cdmp_part_jac", [s, u, dt, P], out)


@lru_cache(maxsize=16)
def part_jacobians_chunk(st: Structure) -> CompiledFunction:
    """:func:`part_jacobians` mapped over :data:`~cdmp.model.primitive.CHUNK` steps (one ``P``
    and ``dt``), compiled and cached on disk."""
    return compile_function(part_jacobians(st).map("cdmp_part_jac_map", "serial", CHUNK, [2, 3], []))

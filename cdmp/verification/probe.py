"""The certification probe: one RK4 step plus the norms certification needs, compiled in batches.

:func:`probe_function` is built from the one symbolic model (:func:`cdmp.model.symbolic.build`);
:func:`batched_probe` maps it over a batch of scenarios and unrolls a chunk of steps, compiled
to C (cached per structure, batch and chunk size).
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca

from .. import quaternion as Q
from ..errors import CompilationError
from ..model.compiled import CompiledFunction, compile_function
from ..model.layout import Layout, Structure
from ..model.symbolic import build

__all__ = ["probe_function", "batched_probe", "probe_rows", "BOUND_CHAINS"]

#: Rows of the probe's norm output ``q``, in order (the angular ones only with ``angular=True``).
_ROWS_LINEAR = ("velocity", "acceleration", "jerk")
_ROWS_ANGULAR = ("angular_velocity", "angular_acceleration", "angular_jerk")

#: Per limit: the probe rows of the bounded quantity ``y``, of ``|y'|`` and of ``|y''|`` (None:
#: the first-order inter-sample bound only).
BOUND_CHAINS = {"linear_velocity": ("velocity", "acceleration", "jerk"),
                "linear_acceleration": ("acceleration", "jerk", None),
                "angular_velocity": ("angular_velocity", "angular_acceleration", "angular_jerk"),
                "angular_acceleration": ("angular_acceleration", "angular_jerk", None)}


def probe_rows(angular: bool) -> Layout:
    """The layout of the probe's norm output ``q`` (one scalar row per name)."""
    return Layout([(n, 1) for n in _ROWS_LINEAR + (_ROWS_ANGULAR if angular else ())])


def _goal_rate(st: Structure, u):
    """``du/dt`` of a goal input moving at its stated (constant) velocities."""
    G = st.goal.split(u)
    rate = {"position": G["velocity"], "velocity": ca.SX.zeros(3)}
    if st.orientation:
        rate["orientation"] = 0.5 * Q.multiply(ca.vertcat(0, G["angular_velocity"]), G["orientation"])
        rate["angular_velocity"] = ca.SX.zeros(3)
    return ca.vertcat(*(rate[name] for name in st.goal))


def probe_function(st: Structure, angular: bool) -> ca.Function:
    """One RK4 step plus the norms certification needs, from the one symbolic model.

    Parameters
    ----------
    st : the model structure
    angular : also return the angular norms (orientation models only)

    Returns
    -------
    casadi.Function
        ``(s, u, dt, P) -> (s_next, q)``: the RK4 step of ``cdmp_step`` and
        ``q = [|v|, |a|, |j|(, |w|, |w'|, |w''|)]`` at the state ``s`` (before the step), in the
        order of :func:`probe_rows`. The jerk is d/dt of the output acceleration along the
        model's own dynamics and the goal's motion (CasADi forward derivatives of the same
        expressions).
    """
    sym = build(st)
    s = ca.SX.sym("s", st.n_state)
    u = ca.SX.sym("u", st.n_goal)
    P = ca.SX.sym("P", st.params.size)
    dt = ca.SX.sym("dt")
    Y = st.output.split(sym.output(s, u, P))
    ds = sym.deriv(s, u, P)
    udot = _goal_rate(st, u)

    def ddt(expr: ca.SX) -> ca.SX:
        return ca.jtimes(expr, s, ds) + ca.jtimes(expr, u, udot)

    nrm = lambda v: ca.sqrt(ca.dot(v, v))
    q = [nrm(Y["velocity"]), nrm(Y["acceleration"]), nrm(ddt(Y["acceleration"]))]
    if st.orientation and angular:
        wd = Y["angular_acceleration"]
        q += [nrm(Y["angular_velocity"]), nrm(wd), nrm(ddt(wd))]
    s_next, _ = sym.step(s, u, dt, P)
    return ca.Function("cdmp_cert_probe", [s, u, dt, P], [s_next, ca.cse(ca.vertcat(*q))])


@lru_cache(maxsize=16)
def batched_probe(st: Structure, M: int, K: int, angular: bool) -> CompiledFunction:
    """:func:`probe_function` over ``M`` scenarios and ``K`` steps, compiled.

    ``(S0 (n_s x M), U (n_goal x K*M), dt, P (n_p x M)) -> (S (n_s x K*M), Q (n_q x K*M))``;
    column ``k*M + m`` is step ``k`` of scenario ``m`` (``S``: the state after the step, ``Q``:
    the norms at the state before it).

    Raises
    ------
    CompilationError : CasADi could not build the function.
    """
    try:
        f = probe_function(st, angular)
        S0 = ca.MX.sym("S0", st.n_state, M)
        U = ca.MX.sym("U", st.n_goal, K * M)
        dt = ca.MX.sym("dt")
        P = ca.MX.sym("P", st.params.size, M)
        fm = f.map(M)
        # K explicit steps over one P: `mapaccum` would map P as well (K copies of it per call)
        x, Ss, Qs = S0, [], []
        for k in range(K):
            x, qk = fm(x, U[:, k * M:(k + 1) * M], dt, P)
            Ss.append(x)
            Qs.append(qk)
        fn = ca.Function(f"cdmp_cert_roll_{M}x{K}{'a' if angular else ''}", [S0, U, dt, P],
                         [ca.horzcat(*Ss), ca.horzcat(*Qs)])
    except RuntimeError as e:
        raise CompilationError(f"cannot build the certification probe for {st}: {e}; "
                               "report this with the model file") from e
    return compile_function(fn)

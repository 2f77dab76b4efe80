"""Certify that the generated velocities (and accelerations) stay within limits over a task envelope.

:func:`certify` returns a :class:`Certificate` whose every part says *how* it was decided:

``exact-vertex``
    For a fixed temporal scaling ``tau`` and a static goal the position DMP is affine in the
    displacement ``d = g - p_0`` (see "Why vertices" below), so ``|p'(t)|`` and ``|p''(t)|`` are
    convex in ``d`` at every time step and their maxima over a box of starts and goals sit at
    corners. The corners are rolled out with the model's compiled RK4 step; the verdict
    ``"proved"`` is a proof for the RK4-discretised system, plus the stated inter-sample bound.
``search``
    Parts that are not linear (orientation through ``exp``, adaptive ``tau`` with a moving goal,
    the ``rotation`` spatial scaling) get seeded sampling of the envelope followed by a batched
    compass (pattern) search from the worst samples. Its verdict is ``"no violation found"``,
    never ``"proved"``.
``sampling``
    Sampling only (``method="sampling"``).
``filter``
    With the planner's safety filter the bound holds by construction whenever its QP is feasible;
    the certificate states the feasibility argument.

Why vertices (diagonal or no spatial scaling, fixed ``tau``, static goal)
-------------------------------------------------------------------------
Per axis ``i`` the transformation system is ``tau e' = z``, ``tau z' = -alpha_z (beta_z e + z)
- S_ii f_i(x)`` with ``S_ii = m_i d_i + (1 - m_i)`` (``m_i`` = 1 where the axis is scaled), started
at ``e(0) = d_i``, ``z(0) = 0`` (at rest). The phase ``x`` does not depend on ``d``. One RK4 step
evaluates the right-hand side four times; each evaluation is affine in ``(e, z)`` plus
``S_ii`` times a function of the stage phase, so the step maps ``(e_k, z_k, S_ii)`` linearly to
``(e_{k+1}, z_{k+1})``, and by induction every sample ``v_k = -z_k / tau``, ``a_k``, ``j_k`` is
affine in ``d``. The start and the goal enter only through ``d`` (``init_state`` uses ``g - p``,
``S`` uses ``g - p_0``), and ``d`` ranges over the box ``D = [g_lo - p_hi, g_hi - p_lo]``; a convex
function of an affine map of ``d`` attains its maximum over ``D`` at one of the 8 corners of ``D``.
Each corner is realised by a vertex pair of ``start_box x goal_box`` (``g_hi`` with ``p_lo`` per
axis, or ``g_lo`` with ``p_hi``): so the 8 rolled-out pairs are 8 of the 64 vertices and their
maximum is the maximum over all 64 (``vertex_mode="all"`` rolls out all 64, for checking).

Time scale. For a constant ``tau`` the flow is ``s' = F(s)/tau``: the trajectory at ``tau`` is
the one at ``tau_ref`` with time stretched by ``tau/tau_ref``, so ``v_tau(t) = (tau_ref/tau)
v_ref(t tau_ref/tau)`` and ``a`` scales with ``(tau_ref/tau)^2``. Peaks therefore fall as ``tau``
grows and the smallest ``tau`` of the envelope is the worst case (RK4 with step ``dt`` at ``tau``
is RK4 with the finer step ``dt tau_ref/tau`` at ``tau_ref``, which the inter-sample bound covers).
Without adaptation ``tau = kappa tau_d``: the worst case is ``kappa_min``. With adaptation and a
static goal ``tau`` stays at ``tau_a = kappa tau_d max(r_min, |W e|/|W e_d|)``, which depends on
``d``; the certificate then rolls out the corners at the lower bound ``tau_lb = kappa_min tau_d
max(r_min, min |W e| / |W e_d|)`` (minimum over the envelope, computed in closed form). This
decouples ``d`` from ``tau`` and is conservative: when it fails, a search decides.

Inter-sample bound. Between samples ``k`` and ``k+1`` (``h = dt``, ``t = t_k + s``) two bounds
hold for a vector signal ``y``:

- first order: ``|y'| <= L`` on the interval gives ``|y(t)| <= min(|y_k| + L s, |y_{k+1}| +
  L (h - s)) <= max(|y_k|, |y_{k+1}|) + L h/2``;
- interpolation: with ``l`` the linear interpolant of ``y_k, y_{k+1}``, ``|l(t)| <=
  max(|y_k|, |y_{k+1}|)`` (convexity) and ``|y(t) - l(t)| <= s (h - s)/2 sup|y''| <= h^2/8
  sup|y''|`` (apply the scalar bound to ``u . y`` with ``u`` along ``y - l``).

For the velocity ``y' = a`` and ``y'' = j``, the jerk: the time derivative of the model's
acceleration output along its own dynamics, differentiated symbolically by CasADi. The certified
peak is ``max_k [max(|v_k|, |v_k+1|) + min(h/2 (A_k + h/2 J_k), h^2/8 J_k)]`` with
``A_k = max(|a_k|, |a_k+1|)``, ``J_k = max(|j_k|, |j_k+1|)``. The jerk itself is taken at the
samples, so the term neglected is of order ``h^3`` times the fourth derivative of the position.
Accelerations use the first-order bound with ``L = J_k`` (neglecting ``O(h^2)``). The RK4 local
error (``O(h^5)``) is not bounded: the proof is for the discretised system.

Horizon. Each scenario is rolled out over ``t in [0, horizon * tau]`` (plus the goal's motion
time); after that the forcing term is gated by ``x <= exp(-alpha_x horizon)`` and the
critically damped system only converges. This is an assumption, stated in the certificate.
"""

from __future__ import annotations

import itertools
import json
import math
import time
from dataclasses import dataclass, field, asdict, replace
from functools import lru_cache

import casadi as ca
import numpy as np

from .. import quaternion as Q
from ..model.compiled import compile_function
from ..errors import InfeasibleLimitsError, InvalidParameterError
from ..io import jsonable
from ..limits import Envelope, Limits
from ..model.layout import OUTPUT_NAMES, Structure
from ..model.symbolic import build


def _jsonable_inf(o):
    """JSON values with +-inf kept as strings, so :meth:`Certificate.from_dict` restores them."""
    return jsonable(o, keep_inf=True)


__all__ = ["Certificate", "certify", "smallest_certified_time_scale", "largest_certified_envelope",
           "LIMIT_NAMES", "VERDICTS_THAT_HOLD"]

#: The limits a certificate can speak about, in order.
LIMIT_NAMES = ("linear_velocity", "angular_velocity", "linear_acceleration", "angular_acceleration")
#: Verdicts under which ``holds`` is True.
VERDICTS_THAT_HOLD = ("proved", "no violation found", "by construction", "not applicable")

FORMAT = "cdmp.Certificate"
VERSION = 1
_BATCH = 8            # scenarios per compiled call
_CHUNK = 128          # steps per compiled call
# quantity rows of the probe: |v|, |a|, |j|, |w|, |w'|, |w''|
_QROWS = {"linear_velocity": (0, 1, 2), "linear_acceleration": (1, 2, None),
          "angular_velocity": (3, 4, 5), "angular_acceleration": (4, 5, None)}


# =========================================================================== the certificate
@dataclass
class Certificate:
    """The verdict of :func:`certify`, with its method, numbers and assumptions.

    Attributes
    ----------
    holds : True when every limit's verdict is one of :data:`VERDICTS_THAT_HOLD`
    method : limit name -> ``"exact-vertex"``, ``"search"``, ``"sampling"`` or ``"filter"``
    verdict : limit name -> ``"proved"`` (exact, for the discretised system), ``"no violation
        found"`` (search/sampling), ``"violated"`` (a rolled-out scenario exceeds the limit at a
        sample: ``worst_case`` is the counterexample), ``"not proved"`` (only the inter-sample or
        conservative bound exceeds it), ``"by construction"`` (filter), ``"not applicable"``
    peak : limit name -> certified (exact part) or largest found (searched part) peak, including
        the inter-sample bound; SI units (m/s, rad/s, m/s², rad/s²)
    sampled_peak : limit name -> the largest value at a sample
    margin : limit name -> ``1 - peak / limit`` (negative: violated or not proved)
    worst_case : limit name -> ``{"scenario": {...}, "time": s}`` where the peak was found
    n_scenarios : number of scenarios rolled out (vertices, samples and search evaluations)
    assumptions : dt, integrator, envelope, horizon, tau bound, arguments used
    statements : limit name -> one paragraph saying why the verdict holds
    seconds : part -> wall time in s (``exact``, ``sampling``, ``search``, ``total``)
    limits : the limits certified (``Limits.to_dict()``)
    """

    holds: bool
    method: dict
    verdict: dict
    peak: dict
    sampled_peak: dict
    margin: dict
    worst_case: dict
    n_scenarios: int
    assumptions: dict
    statements: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    limits: dict = field(default_factory=dict)

    @property
    def proved(self) -> bool:
        """True when every limit is proved or holds by construction (no sampled-only parts)."""
        return all(v in ("proved", "by construction", "not applicable") for v in self.verdict.values())

    def to_dict(self) -> dict:
        """JSON-ready dict (``format``/``version`` tagged)."""
        d = {"format": FORMAT, "version": VERSION}
        d.update(_jsonable_inf(asdict(self)))
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Certificate":
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise InvalidParameterError(f"not a certificate: format must be {FORMAT!r}")
        if d.get("version") != VERSION:
            raise InvalidParameterError(f"certificate schema version {d.get('version')!r}; "
                                        f"this cdmp reads version {VERSION}")
        names = [f for f in cls.__dataclass_fields__]
        missing = [k for k in ("holds", "method", "verdict", "peak", "margin") if k not in d]
        if missing:
            raise InvalidParameterError(f"certificate is missing {missing}")
        kw = {k: d[k] for k in names if k in d}
        num = {"inf": math.inf, "-inf": -math.inf, None: math.nan}
        for k in ("peak", "sampled_peak", "margin"):
            if isinstance(kw.get(k), dict):
                kw[k] = {n: (num[v] if v is None or isinstance(v, str) else float(v)) for n, v in kw[k].items()}
        kw.setdefault("sampled_peak", {})
        kw.setdefault("worst_case", {})
        kw.setdefault("n_scenarios", 0)
        kw.setdefault("assumptions", {})
        return cls(**kw)

    def to_json(self, **kw) -> str:
        return json.dumps(self.to_dict(), **kw)

    @classmethod
    def from_json(cls, text: str) -> "Certificate":
        return cls.from_dict(json.loads(text))

    def summary(self) -> str:
        """Human-readable lines: verdict, method and margin per limit."""
        lines = [f"certificate: {'HOLDS' if self.holds else 'DOES NOT HOLD'} "
                 f"({self.n_scenarios} scenarios, dt={self.assumptions.get('dt')} s, "
                 f"{self.assumptions.get('integrator', 'RK4')})"]
        for k in self.verdict:
            pk, m = self.peak.get(k), self.margin.get(k)
            lines.append(f"  {k:22s} {self.verdict[k]:18s} via {self.method.get(k, '-'):12s} "
                         f"peak {_fmt(pk)} / limit {_fmt(self.limits.get(k))}  margin {_fmt(m)}")
        return "\n".join(lines)


def _fmt(v):
    return "-" if v is None else f"{v:.6g}"



def _probe_function(st: Structure, angular: bool) -> ca.Function:
    """One RK4 step plus the norms certification needs, from the one symbolic model.

    (s, u, dt, P) -> (s_next, q) with q = [|v|, |a|, |j|(, |w|, |w'|, |w''|)] at the state s
    (before the step). The jerk is d/dt of the output acceleration along the model's own
    dynamics and the goal's motion (CasADi forward derivatives of the same expressions).
    """
    sym = build(st)
    L = sym.layout
    s = ca.SX.sym("s", st.n_state)
    u = ca.SX.sym("u", st.n_goal)
    P = ca.SX.sym("P", L.size)
    dt = ca.SX.sym("dt")
    y = sym.output(s, u, P)
    ds = sym.deriv(s, u, P)
    sl = OUTPUT_NAMES(st.orientation)
    if st.orientation:
        qg, wg = u[6:10], u[10:13]
        qgd = 0.5 * Q.multiply(ca.vertcat(0, wg), qg)
        udot = ca.vertcat(u[3:6], ca.SX.zeros(3), qgd, ca.SX.zeros(3))
    else:
        udot = ca.vertcat(u[3:6], ca.SX.zeros(3))

    def part(name):
        a, b = sl[name]
        return y[a:b]

    def ddt(expr):
        return ca.jtimes(expr, s, ds) + ca.jtimes(expr, u, udot)

    nrm = lambda v: ca.sqrt(ca.dot(v, v))  # noqa: E731
    v, a = part("velocity"), part("acceleration")
    q = [nrm(v), nrm(a), nrm(ddt(a))]
    if st.orientation and angular:
        w, wd = part("angular_velocity"), part("angular_acceleration")
        q += [nrm(w), nrm(wd), nrm(ddt(wd))]
    s_next, _ = sym.step(s, u, dt, P)
    return ca.Function("cdmp_cert_probe", [s, u, dt, P], [s_next, ca.cse(ca.vertcat(*q))])


@lru_cache(maxsize=16)
def _batched(st: Structure, M: int, K: int, angular: bool):
    """Compiled (S0 (n_s x M), U (n_goal x K*M), dt, P (n_p x M)) -> (S (n_s x K*M), Q (n_q x K*M)).

    Column ``k*M + m`` is step ``k`` of scenario ``m``.
    """
    f = _probe_function(st, angular)
    S0 = ca.MX.sym("S0", st.n_state, M)
    U = ca.MX.sym("U", st.n_goal, K * M)
    dt = ca.MX.sym("dt")
    P = ca.MX.sym("P", build(st).layout.size, M)
    fm = f.map(M)
    # K explicit steps over one P: `mapaccum` would map P as well (K copies of it per call)
    x, Ss, Qs = S0, [], []
    for k in range(K):
        x, qk = fm(x, U[:, k * M:(k + 1) * M], dt, P)
        Ss.append(x)
        Qs.append(qk)
    S, Qo = ca.horzcat(*Ss), ca.horzcat(*Qs)
    fn = ca.Function(f"cdmp_cert_roll_{M}x{K}{'a' if angular else ''}", [S0, U, dt, P], [S, Qo])
    return compile_function(fn)


class _Roller:
    """Rolls out many scenarios in compiled batches and reduces them on the fly.

    A scenario is a dict with ``start_position`` (3,), ``goal_position`` (3,), ``time_scale``,
    and optionally ``goal_orientation`` (4,), ``goal_velocity`` (3,) and ``tau`` (forces a
    constant tau: ``adapt = 0``, ``kappa = tau / tau_d``).
    """

    def __init__(self, model, dt, horizon, goal_motion_duration, limit_names, nominal):
        self.model = model
        self.nom = nominal
        self.st = model.structure
        self.dt = float(dt)
        self.horizon = float(horizon)
        self.gmd = goal_motion_duration
        self.names = list(limit_names)
        angular = any(n.startswith("angular") for n in self.names) and self.st.orientation
        self.fn = _batched(self.st, _BATCH, _CHUNK, bool(angular))
        self.init = model.compiled("init_state")
        L = model.symbolic.layout
        self.i_kappa = L.span("kappa")[0]
        self.i_adapt = L.span("adapt")[0]
        self.count = 0

    def _prepare(self, sc):
        m = self.model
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
            P[self.i_kappa] = float(sc["tau"]) / m.tau_d
            P[self.i_adapt] = 0.0
        tmove = None
        if moving:
            tmove = k * m.tau_d if self.gmd is None else float(self.gmd)
        U0 = m.goal_sequence(np.zeros(1), g, qg, gd, np.zeros(3) if ori else None, tmove, self.dt)
        pose = p0 if not ori else np.concatenate([p0, q0])
        (s0,) = self.init(pose, np.zeros(6 if ori else 3), U0[:, 0], P)
        tau0 = float(s0.ravel()[1])
        T = self.horizon * tau0 + (tmove if moving else 0.0)
        n = int(math.ceil(T / self.dt - 1e-9)) + 1
        return dict(P=P, s0=s0.ravel(), n=n, g=g, qg=qg, gd=gd, tmove=tmove, moving=moving,
                    U0=U0[:, 0], tau0=tau0)

    def run(self, scenarios):
        """Per scenario and limit: sampled peak, bounded peak and the time of the bounded peak.

        Returns arrays ``sampled (n, L)``, ``bound (n, L)``, ``when (n, L)`` (s).
        """
        nL = len(self.names)
        n = len(scenarios)
        sampled = np.full((n, nL), -np.inf)
        bound = np.full((n, nL), -np.inf)
        when = np.zeros((n, nL))
        st, M, K, dt = self.st, _BATCH, _CHUNK, self.dt
        rows = [_QROWS[nm] for nm in self.names]
        for b0 in range(0, n, M):
            idx = list(range(b0, min(b0 + M, n)))
            preps = [self._prepare(scenarios[i]) for i in idx]
            while len(preps) < M:
                preps.append(preps[-1])
            S = np.asfortranarray(np.stack([p["s0"] for p in preps], axis=1))
            Pb = np.asfortranarray(np.stack([p["P"] for p in preps], axis=1))
            nsteps = np.array([p["n"] for p in preps])
            nmax = int(nsteps.max())
            U3 = np.empty((st.n_goal, K, M))
            static = [not p["moving"] for p in preps]
            for m, p in enumerate(preps):
                if static[m]:
                    U3[:, :, m] = p["U0"][:, None]
            prev = None
            for a in range(0, nmax, K):
                t = (a + np.arange(K)) * dt
                for m, p in enumerate(preps):
                    if not static[m]:
                        U3[:, :, m] = self.model.goal_sequence(t, p["g"], p["qg"], p["gd"],
                                                               np.zeros(3) if p["qg"] is not None else None,
                                                               p["tmove"], dt)
                Sout, Qc = self.fn(S, U3.reshape(st.n_goal, K * M), dt, Pb)
                S = np.asfortranarray(Sout[:, (K - 1) * M:])
                X = np.asarray(Qc).reshape(-1, K, M)
                X = np.where(np.isfinite(X), X, np.inf)
                sidx = a + np.arange(K)
                if prev is not None:
                    X = np.concatenate([prev[:, None, :], X], axis=1)
                    sidx = np.concatenate([[a - 1], sidx])
                prev = X[:, -1, :].copy()
                valid = sidx[:, None] < nsteps[None, :]                    # (L, M)
                pair = valid[1:] & valid[:-1]
                for j, (r0, r1, r2) in enumerate(rows):
                    y = X[r0]
                    ys = np.where(valid, y, -np.inf).max(axis=0)
                    ymax = np.maximum(y[1:], y[:-1])
                    d1 = np.maximum(X[r1][1:], X[r1][:-1])
                    if r2 is None:          # first order: + h/2 max|y'|
                        ex = 0.5 * dt * d1
                    else:                   # min(first order, interpolation: + h^2/8 max|y''|)
                        d2 = np.maximum(X[r2][1:], X[r2][:-1])
                        ex = np.minimum(0.5 * dt * (d1 + 0.5 * dt * d2), 0.125 * dt * dt * d2)
                    B = np.where(pair, ymax + ex, -np.inf)
                    if B.shape[0] == 0:
                        B = np.where(valid, y, -np.inf)
                        kk = np.argmax(B, axis=0)
                        bmax = B[kk, np.arange(M)]
                        tk = sidx[kk] * dt
                    else:
                        kk = np.argmax(B, axis=0)
                        bmax = B[kk, np.arange(M)]
                        second = y[kk + 1, np.arange(M)] > y[kk, np.arange(M)]
                        tk = (sidx[kk] + second) * dt
                    for m in range(len(idx)):
                        i = idx[m]
                        sampled[i, j] = max(sampled[i, j], ys[m])
                        if bmax[m] > bound[i, j]:
                            bound[i, j] = bmax[m]
                            when[i, j] = tk[m]
            self.count += len(idx)
        return sampled, bound, when


# =========================================================================== envelope geometry
def _nominal_box(box, nominal):
    if box is None:
        v = np.asarray(nominal, float)
        return v.copy(), v.copy()
    return np.asarray(box[0], float), np.asarray(box[1], float)


def _distance_to_box(lo, hi):
    """Smallest |d| over the box [lo, hi]."""
    c = np.clip(0.0, lo, hi)
    return float(np.linalg.norm(c))


class _Space:
    """The envelope as a unit cube ``[0, 1]^k`` (for sampling and search).

    Coordinates: non-degenerate axes of the start box and the goal box, the time scale
    (when a range), the goal rotation (rotation vector in the ball of radius ``goal_rotation``,
    cube mapped then projected onto the ball) and the goal velocity (ball of radius
    ``goal_speed``, same map).
    """

    def __init__(self, model, env: Envelope, nominal):
        self.model, self.env, self.nom = model, env, nominal
        self.p_lo, self.p_hi = _nominal_box(env.start_box, nominal.start_position)
        self.g_lo, self.g_hi = _nominal_box(env.goal_box, nominal.goal_position)
        self.dims = []
        for i in range(3):
            if self.p_hi[i] > self.p_lo[i]:
                self.dims.append(("p", i))
        for i in range(3):
            if self.g_hi[i] > self.g_lo[i]:
                self.dims.append(("g", i))
        k0, k1 = env.time_scale
        if k1 > k0:
            self.dims.append(("k", 0))
        self.rot = model.has_orientation and env.goal_rotation > 0
        if self.rot:
            self.dims += [("r", i) for i in range(3)]
        if env.goal_speed > 0:
            self.dims += [("v", i) for i in range(3)]
        self.k = len(self.dims)

    def scenario(self, u) -> dict:
        env, m = self.env, self.model
        p = 0.5 * (self.p_lo + self.p_hi)
        g = 0.5 * (self.g_lo + self.g_hi)
        if env.start_box is None:
            p = self.nom.start_position.copy()
        if env.goal_box is None:
            g = self.nom.goal_position.copy()
        kap = env.time_scale[0]
        r, v = np.zeros(3), np.zeros(3)
        for (kind, i), ui in zip(self.dims, u):
            if kind == "p":
                p[i] = self.p_lo[i] + (self.p_hi[i] - self.p_lo[i]) * ui
            elif kind == "g":
                g[i] = self.g_lo[i] + (self.g_hi[i] - self.g_lo[i]) * ui
            elif kind == "k":
                kap = env.time_scale[0] + (env.time_scale[1] - env.time_scale[0]) * ui
            elif kind == "r":
                r[i] = env.goal_rotation * (2 * ui - 1)
            else:
                v[i] = env.goal_speed * (2 * ui - 1)
        sc = {"start_position": p, "goal_position": g, "time_scale": float(kap)}
        if m.has_orientation:
            nr = np.linalg.norm(r)
            if nr > env.goal_rotation:
                r *= env.goal_rotation / nr
            sc["goal_orientation"] = Q.multiply(Q.from_rotation_vector(r), self.nom.goal_orientation)
        if env.goal_speed > 0:
            nv = np.linalg.norm(v)
            if nv > env.goal_speed:
                v *= env.goal_speed / nv
            sc["goal_velocity"] = v
        return sc

    def neutral(self):
        """Unit coordinates of the nominal-ish scenario: box centres, kappa_min, no rotation, still goal."""
        u = np.full(self.k, 0.5)
        for j, (kind, _) in enumerate(self.dims):
            if kind == "k":
                u[j] = 0.0
        return u

    def corner_points(self, cap=64):
        """Corners of the position dims (others neutral), at most ``cap``."""
        pos = [j for j, (kind, _) in enumerate(self.dims) if kind in "pg"]
        out = []
        for bits in itertools.product((0.0, 1.0), repeat=len(pos)):
            u = self.neutral()
            u[pos] = bits
            out.append(u)
            if len(out) >= cap:
                break
        return out


@dataclass
class _Nominal:
    start_position: np.ndarray
    goal_position: np.ndarray
    start_orientation: np.ndarray | None
    goal_orientation: np.ndarray | None

    def to_dict(self):
        return {k: (None if v is None else np.asarray(v).tolist()) for k, v in asdict(self).items()}


def _nominal_task(model, nominal) -> _Nominal:
    nominal = dict(nominal or {})
    unknown = set(nominal) - {"start_position", "goal_position", "start_orientation", "goal_orientation"}
    if unknown:
        raise InvalidParameterError(f"nominal: unknown key(s) {sorted(unknown)}; valid: start_position, "
                                    "goal_position, start_orientation, goal_orientation")
    out = {}
    for k, n in (("start_position", 3), ("goal_position", 3), ("start_orientation", 4), ("goal_orientation", 4)):
        v = nominal.get(k)
        if v is None:
            v = getattr(model, k)
        elif k.endswith("orientation") and not model.has_orientation:
            raise InvalidParameterError(f"nominal {k} given, but this is a position-only model")
        if v is not None:
            v = np.asarray(v, dtype=float).reshape(-1)
            if v.size != n or not np.isfinite(v).all():
                raise InvalidParameterError(f"nominal {k} must be {n} finite numbers, got {v}")
            if n == 4:
                nv = np.linalg.norm(v)
                if abs(nv - 1) > 1e-2:
                    raise InvalidParameterError(f"nominal {k} must be a unit quaternion wxyz (norm {nv:.4g})")
                v = v / nv
        out[k] = v
    return _Nominal(**out)


def _extra_scenario(model, extra, k0, nom):
    """A scenario from one of ``Envelope.samples`` (missing keys: the nominal task)."""
    sc = {"start_position": np.asarray(extra.get("start_position", nom.start_position), float),
          "goal_position": np.asarray(extra.get("goal_position", nom.goal_position), float),
          "time_scale": float(extra.get("time_scale", k0))}
    for k in ("goal_orientation", "goal_velocity"):
        if extra.get(k) is not None:
            sc[k] = np.asarray(extra[k], float)
    if not model.has_orientation:
        sc.pop("goal_orientation", None)
    return sc


def _flat(sc):
    return np.concatenate([np.atleast_1d(np.asarray(v, float)).ravel() for k, v in sorted(sc.items())])


def _scenario_json(sc):
    return {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in sc.items()}


# =========================================================================== certify
def _statement_filter(name, filt, lim):
    """Why the planner's filter enforces limit ``name`` (see cdmp.filter / cdmp.planner)."""
    kind = "velocity" if name.endswith("velocity") else "acceleration"
    head = ("The planner's QP filter emits the twist closest to the DMP's inside "
            "B(0, v_max) ∩ B(v_prev, a_max dt) (per linear/angular part; the acceleration ball only when "
            "an acceleration bound is set), solved exactly as a projection onto two balls and scaled "
            "so that the bound holds to one rounding: the bound holds by construction whenever the QP "
            "is feasible. ")
    if filt == "temporal":
        head = ("The temporal filter raises tau until the DMP's own twist respects the bounds (the "
                "path is kept), with the QP projection as a backstop: the bound holds by "
                "construction whenever the QP is feasible. ")
    feas = ("Feasibility: with velocity-only limits the zero twist satisfies every constraint, so the "
            "QP is always feasible. With acceleration limits the previously executed twist v_prev lies "
            "in B(0, v_max) (by induction from a start at rest) and in B(v_prev, a_max dt) (zero "
            "acceleration), so the intersection is never empty; it can only be empty if the start "
            "twist exceeds v_max + a_max dt, and then the velocity bound wins and the acceleration "
            "bound is violated for that step (the planner reports it). With joint-position limits "
            "(robot model) holding v_prev can run into a limit: feasibility then needs the braking "
            "condition qdot^2 <= 2 qddot_max (distance to the limit), imposed as a joint-velocity "
            "bound.")
    if kind == "acceleration":
        feas += " This limit holds for the backward difference (v_k - v_(k-1))/dt of the executed twists."
    return head + feas


def certify(model, limits: Limits, envelope: Envelope | None = None, method: str = "auto",
            dt: float | None = None, filter: str | None = None, samples: int = 64, seed: int = 0,
            *, search_starts: int = 3, search_evals: int = 120, search_dt: float | None = None,
            recheck: int = 8, horizon: float = 1.5,
            goal_motion_duration: float | None = None, vertex_mode: str = "displacement",
            nominal: dict | None = None) -> Certificate:
    """Certify that the model's generated motion stays within ``limits`` over ``envelope``.

    Parameters
    ----------
    model : CompositeDMP
    limits : Limits (velocity and, optionally, acceleration bounds; SI units)
    envelope : Envelope (None: the nominal task only)
    method : ``"auto"`` (exact where the dynamics are linear, search elsewhere),
        ``"exact-vertex"`` (raise if a part is not linear), ``"search"`` or ``"sampling"``
    dt : s, the RK4 step certified (default 0.001 s, the planner's default)
    filter : None/``"none"`` (certify the DMP itself), ``"qp"`` or ``"temporal"`` (the planner's
        filter enforces all four bounds on the executed twist: verdict ``"by construction"``, the
        statements give the feasibility argument; nothing is rolled out, margin 0 and peak = limit
        are the guaranteed values)
    samples : seeded random scenarios for the sampled/searched parts
    seed : seed of ``numpy.random.default_rng``
    search_starts : local searches started from the worst samples, per limit
    search_evals : rollouts per limit spent by the search
    search_dt : s, RK4 step of the sampling and the search (default ``max(dt, 0.005)``); when
        coarser than ``dt``, the ``recheck`` worst scenarios found per limit are rolled out again
        at ``dt`` and only those decide the verdict and the peak
    horizon : each scenario is rolled out over ``[0, horizon * tau]`` (+ the goal's motion)
    goal_motion_duration : s the goal moves (envelopes with ``goal_speed``); default ``kappa tau_d``
    nominal : the nominal task: ``start_position``, ``goal_position`` (used where a box is None),
        ``start_orientation`` and ``goal_orientation`` (centre of the goal-rotation cone); missing
        keys: the demonstration's
    vertex_mode : ``"displacement"`` (the 8 vertex pairs whose displacements are the corners of
        ``goal_box - start_box``; exact, see the module docstring) or ``"all"`` (all 64)

    Returns
    -------
    Certificate
    """
    t_start = time.perf_counter()
    from ..model.primitive import CompositeDMP
    if not isinstance(model, CompositeDMP):
        raise InvalidParameterError(f"model must be a cdmp.CompositeDMP, got {type(model).__name__}")
    if not isinstance(limits, Limits):
        raise InvalidParameterError(f"limits must be a cdmp.Limits, got {type(limits).__name__}")
    if not limits.items():
        raise InvalidParameterError("limits has no bound set; give e.g. Limits(linear_velocity=0.25)")
    env = Envelope() if envelope is None else envelope
    if not isinstance(env, Envelope):
        raise InvalidParameterError(f"envelope must be a cdmp.Envelope or None, got {type(env).__name__}")
    if method not in ("auto", "exact-vertex", "search", "sampling"):
        raise InvalidParameterError(
            f"method must be 'auto', 'exact-vertex', 'search' or 'sampling', got {method!r}")
    if filter in (None, "none"):
        filter = None
    elif filter not in ("qp", "temporal"):
        raise InvalidParameterError(f"filter must be None, 'none', 'qp' or 'temporal', got {filter!r}")
    if vertex_mode not in ("displacement", "all"):
        raise InvalidParameterError(f"vertex_mode must be 'displacement' or 'all', got {vertex_mode!r}")
    dt = 0.001 if dt is None else dt
    for nm, v, lo in (("dt", dt, 0.0), ("horizon", horizon, 0.0)):
        if not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and v > lo):
            raise InvalidParameterError(f"{nm} must be a number > {lo}, got {v!r}")
    for nm, v in (("samples", samples), ("search_starts", search_starts), ("search_evals", search_evals)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise InvalidParameterError(f"{nm} must be an integer >= 0, got {v!r}")
    if search_dt is not None and not (isinstance(search_dt, (int, float, np.floating))
                                      and math.isfinite(search_dt) and search_dt > 0):
        raise InvalidParameterError(f"search_dt must be a number > 0 (or None), got {search_dt!r}")
    if isinstance(recheck, bool) or not isinstance(recheck, (int, np.integer)) or recheck < 1:
        raise InvalidParameterError(f"recheck must be an integer >= 1, got {recheck!r}")
    if goal_motion_duration is not None and not (goal_motion_duration >= 0):
        raise InvalidParameterError(f"goal_motion_duration must be >= 0 s, got {goal_motion_duration}")
    dt, horizon = float(dt), float(horizon)
    nom = _nominal_task(model, nominal)
    pr = model.params
    ori = model.has_orientation
    lims = dict(limits.items())
    names = [n for n in LIMIT_NAMES if n in lims]

    method_of, verdict, peak, sampled_peak, worst, statements = {}, {}, {}, {}, {}, {}
    seconds = {}
    details = {}

    # ---- limits not applicable / enforced by the filter ---------------------------------------
    todo = []
    for nm in names:
        if nm.startswith("angular") and not ori:
            method_of[nm], verdict[nm] = "none", "not applicable"
            statements[nm] = "Position-only model: no orientation, no angular motion."
            continue
        if filter is not None:
            method_of[nm], verdict[nm] = "filter", "by construction"
            peak[nm] = sampled_peak[nm] = lims[nm]
            statements[nm] = _statement_filter(nm, filter, lims[nm])
            continue
        todo.append(nm)

    rollers = []

    def make_roller(nms, step=None):
        r = _Roller(model, dt if step is None else step, horizon, goal_motion_duration, nms, nom)
        rollers.append(r)
        return r
    static_goal = env.goal_speed == 0
    linear_ok = pr.spatial_scaling in ("diagonal", "none")
    adaptive = pr.tau_adaptation
    k0, k1 = env.time_scale

    # ---- exact part ---------------------------------------------------------------------------
    exact_names = [n for n in todo if n.startswith("linear")]
    # a moving goal keeps the position DMP affine in (d, goal velocity) only with a fixed tau
    moving_exact = (not static_goal) and (not adaptive) and k0 == k1
    if method == "exact-vertex":
        bad = [n for n in todo if n.startswith("angular")]
        why = None
        if bad:
            why = f"{bad} (orientation is not linear)"
        elif not linear_ok:
            why = f"spatial_scaling={pr.spatial_scaling!r} (not linear in the goal)"
        elif not static_goal and not moving_exact:
            why = "a moving goal (goal_speed > 0) with adaptive tau or a time-scale range"
        if why:
            raise InvalidParameterError(f"method='exact-vertex' cannot certify {why}; use method='auto'")
    use_exact = (method in ("auto", "exact-vertex") and linear_ok and (static_goal or moving_exact)
                 and exact_names)
    conservative = adaptive or not static_goal
    search_names = [n for n in todo if not (use_exact and n in exact_names)]
    tau_lb = None
    if use_exact:
        t0 = time.perf_counter()
        p_lo, p_hi = _nominal_box(env.start_box, nom.start_position)
        g_lo, g_hi = _nominal_box(env.goal_box, nom.goal_position)
        if adaptive:
            dmin = _distance_to_box(g_lo - p_hi, g_hi - p_lo)
            dp_d, do_d = model.demo_displacement()
            rho = pr.rho
            ed2 = float(dp_d @ dp_d) + (rho ** 2 * float(do_d @ do_d) if ori else 0.0)
            if ed2 > 1e-12:
                rot = 0.0
                if ori:     # |2 log(q_g q0^-1)| >= |2 log(q_g,nom q0^-1)| - goal_rotation
                    do_n = Q.log_error(nom.goal_orientation, nom.start_orientation)
                    rot = max(0.0, float(np.linalg.norm(do_n)) - env.goal_rotation)
                r_lb = math.sqrt(dmin ** 2 + rho ** 2 * rot ** 2) / math.sqrt(ed2)
            else:
                r_lb = 1.0
            tau_lb = k0 * model.tau_d * max(pr.tau_min_ratio, r_lb)
        else:
            tau_lb = k0 * model.tau_d
        scen = []
        if vertex_mode == "displacement":
            for bits in itertools.product((False, True), repeat=3):
                b = np.array(bits)
                scen.append({"start_position": np.where(b, p_lo, p_hi),
                             "goal_position": np.where(b, g_hi, g_lo), "time_scale": k0, "tau": tau_lb})
        else:
            for bp in itertools.product((False, True), repeat=3):
                for bg in itertools.product((False, True), repeat=3):
                    scen.append({"start_position": np.where(bp, p_hi, p_lo),
                                 "goal_position": np.where(bg, g_hi, g_lo), "time_scale": k0,
                                 "tau": tau_lb})
        if not static_goal:     # corners of the cube enclosing the ball of goal velocities
            cube = [env.goal_speed * np.array(b, float) for b in itertools.product((-1, 1), repeat=3)]
            scen = [dict(sc, goal_velocity=v) for sc in scen for v in cube]
        uniq, seen = [], set()
        for s in scen:
            key = tuple(np.round(np.concatenate([s["start_position"], s["goal_position"],
                                                 s.get("goal_velocity", np.zeros(3))]), 15))
            if key not in seen:
                seen.add(key)
                uniq.append(s)
        n_vertex = len(uniq)
        for extra in env.samples:      # explicit extra tasks of the envelope: real scenarios
            uniq.append(_extra_scenario(model, extra, k0, nom))
        ex_roller = make_roller(exact_names)
        smp, bnd, when = ex_roller.run(uniq)
        seconds["exact"] = time.perf_counter() - t0
        for nm in exact_names:
            j = exact_names.index(nm)
            i = int(np.argmax(bnd[:, j]))
            lim = lims[nm]
            pk, spk = float(bnd[i, j]), float(smp[:, j].max())
            sc = dict(uniq[i])
            if not adaptive:
                sc.pop("tau", None)         # tau = kappa tau_d: a real task of the envelope
            details[nm] = {"exact_bound": pk, "exact_sampled": spk, "tau_lb": tau_lb,
                           "n_vertices": n_vertex, "n_extra_samples": len(uniq) - n_vertex}
            order = "velocity" if nm.endswith("velocity") else "acceleration"
            scale = "1/tau" if order == "velocity" else "1/tau^2"
            base = (f"Exact-vertex: for a fixed tau and a static goal the position DMP ({pr.spatial_scaling} "
                    f"spatial scaling) is affine in d = g - p0 at every RK4 sample, so |p{chr(39) * (1 if order == 'velocity' else 2)}| "
                    f"is convex in d and its maximum over goal_box - start_box is at one of its corners; "
                    f"{n_vertex} vertex scenario(s) rolled out at dt={dt:g} s with tau={tau_lb:.6g} s. ")
            if not static_goal:
                base = base.replace("and a static goal", "and a goal moving at constant velocity")
                base = base.replace("affine in d = g - p0", "affine in (d = g - p0, goal velocity)")
                base += (f"The goal velocities (ball of radius {env.goal_speed:g} m/s) are enclosed in a "
                         f"cube whose 8 corners are rolled out with each displacement corner "
                         f"(conservative); the goal moves for "
                         f"{(k0 * model.tau_d if goal_motion_duration is None else goal_motion_duration):g} s "
                         f"and kappa = {k0:g} is fixed. ")
            elif adaptive:
                base += (f"Adaptive tau: tau >= {tau_lb:.6g} s over the envelope (closed-form lower bound), "
                         f"and peaks scale like {scale}, so this bound is conservative. ")
            else:
                base += (f"tau = kappa tau_d with kappa >= {k0:g}; peaks scale like {scale} (exact time "
                         "scaling of the flow), so kappa_min is the worst case. ")
            base += ("Between samples: max(|y_k|, |y_k+1|) + min(dt/2 x bound of |y'|, dt^2/8 x bound "
                     "of |y''|) on the interval (velocity; dt/2 x bound of |y'| for accelerations); "
                     "proof for the RK4-discretised system.")
            if pk <= lim:
                method_of[nm], verdict[nm] = "exact-vertex", "proved"
                peak[nm], sampled_peak[nm] = pk, spk
                worst[nm] = {"scenario": _scenario_json(sc), "time": float(when[i, j])}
                statements[nm] = base
            elif not conservative and spk > lim:
                ii = int(np.argmax(smp[:, j]))
                method_of[nm], verdict[nm] = "exact-vertex", "violated"
                peak[nm], sampled_peak[nm] = pk, spk
                sc = dict(uniq[ii])
                sc.pop("tau", None)
                worst[nm] = {"scenario": _scenario_json(sc), "time": float(when[ii, j])}
                statements[nm] = base + f" The vertex scenario in worst_case reaches {spk:.6g} > {lim:g}."
            elif not conservative:
                method_of[nm], verdict[nm] = "exact-vertex", "not proved"
                peak[nm], sampled_peak[nm] = pk, spk
                worst[nm] = {"scenario": _scenario_json(sc), "time": float(when[i, j])}
                statements[nm] = base + (f" Samples stay below {lim:g} but the inter-sample bound "
                                         f"({pk:.6g}) does not: certify at a smaller dt.")
            else:
                search_names.append(nm)    # the conservative bound failed: search decides
                statements[nm] = base + " The conservative bound exceeds the limit; a search decides."

    # ---- sampled / searched part --------------------------------------------------------------
    if search_names:
        search_names = [n for n in names if n in search_names]
        space = _Space(model, env, nom)
        rng = np.random.default_rng(seed)
        t0 = time.perf_counter()
        U = [space.neutral()]
        if space.k > 0:         # (a nominal envelope is one task)
            U += space.corner_points() + [rng.random(space.k) for _ in range(samples)]
        scen = [space.scenario(u) for u in U]
        for extra in env.samples:
            scen.append(_extra_scenario(model, extra, k0, nom))
            U.append(None)
        if search_dt is None:
            search_dt = max(dt, 0.005)
        coarse = float(search_dt) != dt
        roller = make_roller(search_names, float(search_dt) if coarse else None)
        fine = make_roller(search_names) if coarse else None
        smp, bnd, when = roller.run(scen)
        seconds["sampling"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        do_search = method != "sampling" and space.k > 0 and search_evals > 0 and search_starts > 0
        for nm in search_names:
            j = search_names.index(nm)
            lim = lims[nm]
            all_s, all_b, all_w, all_sc = [smp[:, j]], [bnd[:, j]], [when[:, j]], list(scen)
            n_eval = 0
            details.setdefault(nm, {}).update(n_samples=len(scen), search_dt=float(search_dt or dt))
            if do_search:
                order = [i for i in np.argsort(-bnd[:, j]) if U[i] is not None]
                starts = []
                for i in order:
                    if all(np.linalg.norm(U[i] - U[s]) > 1e-9 for s in starts):
                        starts.append(i)
                    if len(starts) >= search_starts:
                        break
                X = [U[i].copy() for i in starts]
                fX = [bnd[i, j] for i in starts]
                h = [0.25] * len(X)
                while n_eval < search_evals:
                    active = [a for a in range(len(X)) if h[a] >= 1.0 / 256]
                    if not active:
                        break
                    cand, owner = [], []
                    for a in active:
                        for d in range(space.k):
                            for sgn in (1.0, -1.0):
                                c = X[a].copy()
                                c[d] = min(1.0, max(0.0, c[d] + sgn * h[a]))
                                if abs(c[d] - X[a][d]) > 0:
                                    cand.append(c)
                                    owner.append(a)
                    if not cand:
                        break
                    csc = [space.scenario(c) for c in cand]
                    cs, cb, cw = roller.run(csc)
                    n_eval += len(cand)
                    all_s.append(cs[:, j])
                    all_b.append(cb[:, j])
                    all_w.append(cw[:, j])
                    all_sc += csc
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
            details[nm]["n_search_evals"] = n_eval
            S_, B_, W_ = np.concatenate(all_s), np.concatenate(all_b), np.concatenate(all_w)
            if coarse:      # re-roll the worst distinct scenarios at dt: only these decide
                pick = []
                for q in np.argsort(-B_):
                    if len(pick) >= max(1, recheck):
                        break
                    if all(not np.allclose(_flat(all_sc[q]), _flat(all_sc[r])) for r in pick):
                        pick.append(int(q))
                for q in np.argsort(-S_)[:2]:
                    if int(q) not in pick:
                        pick.append(int(q))
                all_sc = [all_sc[q] for q in pick]
                fs, fb, fw = fine.run(all_sc)
                S_, B_, W_ = fs[:, j], fb[:, j], fw[:, j]
                details[nm]["rechecked_at_dt"] = len(pick)
            i = int(np.argmax(B_))
            pk, spk = float(B_[i]), float(S_.max())
            method_of[nm] = "search" if do_search else "sampling"
            peak[nm], sampled_peak[nm] = pk, spk
            why = []
            if nm.startswith("angular"):
                why.append("orientation is not linear (exp map)")
            if not linear_ok:
                why.append(f"spatial_scaling={pr.spatial_scaling!r} is not linear in the goal")
            if not static_goal:
                why.append("moving goal")
            if adaptive and not static_goal:
                why.append("adaptive tau")
            if method in ("search", "sampling"):
                why.append(f"method={method!r} requested")
            txt = (f"{'Search' if do_search else 'Sampling'}: {len(scen)} seeded scenarios (seed {seed})"
                   + (f" and {n_eval} compass-search rollouts from the {len(X)} worst" if do_search else "")
                   + (f" at dt={float(search_dt):g} s, the {len(all_sc)} worst re-rolled at dt={dt:g} s"
                      if coarse else "")
                   + f" ({'; '.join(why) or 'not linear'}); inter-sample bound as for the exact part. "
                   "Not a proof: 'no violation found'.")
            statements[nm] = (statements.get(nm, "") + " " + txt).strip()
            if spk > lim:
                ii = int(np.argmax(S_))
                verdict[nm] = "violated"
                worst[nm] = {"scenario": _scenario_json(all_sc[ii]), "time": float(W_[ii])}
            else:
                verdict[nm] = "no violation found" if pk <= lim else "not proved"
                worst[nm] = {"scenario": _scenario_json(all_sc[i]), "time": float(W_[i])}
        seconds["search"] = time.perf_counter() - t0

    margin = {nm: (1.0 - peak[nm] / lims[nm]) for nm in names if nm in peak}
    holds = all(verdict[nm] in VERDICTS_THAT_HOLD for nm in names)
    seconds["total"] = time.perf_counter() - t_start
    assumptions = {
        "dt": dt, "integrator": "RK4", "envelope": env.to_dict(), "horizon_tau": horizon,
        "goal_motion_duration": goal_motion_duration, "filter": filter, "method_requested": method,
        "vertex_mode": vertex_mode, "seed": seed, "nominal": nom.to_dict(), "samples": samples, "tau_lower_bound": tau_lb,
        "tau_adaptation": adaptive, "spatial_scaling": pr.spatial_scaling,
        "start": "at rest", "inter_sample_bound":
            "velocity: max(|v_k|,|v_k+1|) + min(dt/2 (A + dt/2 J), dt^2/8 J), A = max(|a_k|,|a_k+1|), "
            "J = max(|j_k|,|j_k+1|); acceleration: max(|a_k|,|a_k+1|) + dt/2 J; neglects O(dt^3) "
            "(velocity) / O(dt^2) (acceleration) and the RK4 local error",
        "details": details,
    }
    return Certificate(holds=bool(holds), method=method_of, verdict=verdict, peak=peak,
                       sampled_peak=sampled_peak, margin=margin, worst_case=worst,
                       n_scenarios=int(sum(r.count for r in rollers)), assumptions=assumptions,
                       statements=statements, seconds=seconds, limits=limits.to_dict())


# =========================================================================== inverse problems
def smallest_certified_time_scale(model, limits: Limits, envelope: Envelope | None = None,
                                  rtol: float = 1e-3, kappa_bounds=(1e-3, 1e3), **certify_kw):
    """The smallest time scale ``kappa`` (fastest motion) for which :func:`certify` holds.

    The envelope's time-scale range is replaced by ``(kappa, max(kappa, kappa_max))``. Peaks fall
    as kappa grows (exactly for static goals, see the module docstring), so bisection on
    ``log kappa`` applies.

    Returns
    -------
    (kappa, Certificate) : ``kappa`` within ``rtol`` (relative) above the threshold.

    Raises
    ------
    InfeasibleLimitsError : when no kappa up to ``kappa_bounds[1]`` certifies.
    """
    env = Envelope() if envelope is None else envelope
    if not (0 < rtol < 1):
        raise InvalidParameterError(f"rtol must be in (0, 1), got {rtol}")
    kmax = env.time_scale[1]

    def run(k):
        return certify(model, limits, replace(env, time_scale=(k, max(k, kmax))), **certify_kw)

    k = env.time_scale[0]
    c = run(k)
    if c.holds:
        hi, chi = k, c
        lo = k / 2
        while lo >= kappa_bounds[0]:
            cl = run(lo)
            if not cl.holds:
                break
            hi, chi, lo = lo, cl, lo / 2
        else:
            return hi, chi
    else:
        lo, hi = k, 2 * k
        while True:
            if hi > kappa_bounds[1]:
                raise InfeasibleLimitsError(
                    f"no time scale up to {kappa_bounds[1]:g} certifies {limits.to_dict()} over this "
                    "envelope; relax the limits or shrink the envelope",
                    smallest_feasible=dict(c.peak))
            chi = run(hi)
            if chi.holds:
                break
            lo, hi = hi, 2 * hi
    while hi / lo - 1 > rtol:
        mid = math.sqrt(lo * hi)
        cm = run(mid)
        if cm.holds:
            hi, chi = mid, cm
        else:
            lo = mid
    return hi, chi


def _scaled_envelope(env: Envelope, s: float) -> Envelope:
    def box(b):
        if b is None:
            return None
        lo, hi = np.asarray(b[0], float), np.asarray(b[1], float)
        c, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
        return (c - s * r, c + s * r)
    return replace(env, start_box=box(env.start_box), goal_box=box(env.goal_box),
                   goal_rotation=min(math.pi, env.goal_rotation * s), goal_speed=env.goal_speed * s)


def largest_certified_envelope(model, limits: Limits, envelope: Envelope, max_scale: float = 1.0,
                               rtol: float = 1e-2, **certify_kw):
    """The largest scaled copy of ``envelope`` over which :func:`certify` holds.

    The boxes are scaled about their centres by ``s``, and ``goal_rotation`` and ``goal_speed``
    by ``s`` (the time-scale range is kept); ``s`` is found by bisection in ``[0, max_scale]``
    (a bigger envelope contains a smaller one, so the verdict is monotone for proofs, and
    assumed so for searched parts).

    Returns
    -------
    (s, Envelope, Certificate)

    Raises
    ------
    InfeasibleLimitsError : when even the centre scenario (``s = 0``) does not certify.
    """
    if not isinstance(envelope, Envelope):
        raise InvalidParameterError("envelope must be a cdmp.Envelope")
    if not (max_scale > 0 and 0 < rtol < 1):
        raise InvalidParameterError(f"need max_scale > 0 and 0 < rtol < 1, got {max_scale}, {rtol}")
    run = lambda s: certify(model, limits, _scaled_envelope(envelope, s), **certify_kw)  # noqa: E731
    c = run(max_scale)
    if c.holds:
        return max_scale, _scaled_envelope(envelope, max_scale), c
    c0 = run(0.0)
    if not c0.holds:
        raise InfeasibleLimitsError(
            "the limits fail even at the envelope's centre; relax them or slow the motion "
            "(smallest_certified_time_scale)", smallest_feasible=dict(c0.peak))
    lo, hi, clo = 0.0, max_scale, c0
    while hi - lo > rtol * max_scale:
        mid = 0.5 * (lo + hi)
        cm = run(mid)
        if cm.holds:
            lo, clo = mid, cm
        else:
            hi = mid
    return lo, _scaled_envelope(envelope, lo), clo

"""The composite DMP: parameters, fitting (``lstsq``, ``gd``), rollouts and model files.

:func:`fit` learns the six RBF networks (3 position + 3 orientation) from one
:class:`~cdmp.Demonstration`; :meth:`CompositeDMP.rollout` replays the model
toward new, possibly moving goals as one compiled CasADi call per chunk of
steps (no per-step Python loop). Both evaluate functions of the one symbolic
model in :mod:`cdmp.model`.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field, asdict, fields

import numpy as np

from . import quaternion as Q
from .compiled import compile_function
from .demonstration import Demonstration
from .errors import InvalidInputError, InvalidParameterError, ModelFileError
from .io import jsonable as _jsonable
from .model import Structure, build, OUTPUT_NAMES

__all__ = ["DMPParams", "CompositeDMP", "Trajectory", "fit", "FORMAT", "VERSION"]

FORMAT = "cdmp.CompositeDMP"
VERSION = 1
CHUNK = 256                 # steps per compiled rollout call
MAX_ROLLOUT_STEPS = 20_000_000
_COMPILED: dict = {}        # (Structure, function name) -> CompiledFunction, per process


@dataclass(frozen=True)
class DMPParams:
    """DMP hyper-parameters (defaults: the paper's Table 1).

    Parameters
    ----------
    n_basis : N, basis functions per degree of freedom (>= 2)
    alpha_z, beta_z : gains of the transformation systems (beta_z = alpha_z/4 is critical damping)
    alpha_x : canonical-system gain; default ``ln(100)`` so that ``x(tau) = 0.01``
    gamma : gain of the temporal-scaling law (paper eq. 20)
    rho : weight of radians against metres in ``W = diag(1,1,1,rho,rho,rho)`` (paper: 1)
    spatial_scaling : ``"diagonal"`` (the paper: ``diag(g - p_0)``, and Koutras'
        ``diag(2 log(q_g conj(q_0)))`` for orientation), ``"rotation"`` (the demonstrated
        displacement, and the demonstrated rotation vector, rotated and uniformly scaled onto
        the new ones: shapes are kept) or ``"none"``
    basis : ``"normalized"`` (``x sum w psi / sum psi``, convergent) or ``"plain"`` (eqs. 23-24)
    width_factor : RBF widths ``h_i = width_factor / (c_{i+1} - c_i)^2``
    tau_adaptation : adapt tau to the goal distance (eqs. 20-22); False keeps ``tau = kappa tau_d``
    tau_min_ratio : floor of ``tau_a`` as a fraction of ``kappa tau_d`` (goal back at the start)
    orientation_target : ``"log"`` (derivatives of ``e_o``; exact) or ``"omega"`` (the
        paper's eq. 28: ``e_o' ~ -omega``, a small-error approximation)
    zero_displacement_tol : m (and rad) below which a demonstrated displacement axis is
        not spatially scaled (no division by ~0)
    ridge : relative ridge regularisation of ``lstsq`` (times ``trace(Phi^T Phi)/N``)
    """

    n_basis: int = 10
    alpha_z: float = 60.0
    beta_z: float = 15.0
    alpha_x: float | None = None
    gamma: float = 2.0
    rho: float = 1.0
    spatial_scaling: str = "diagonal"
    basis: str = "normalized"
    width_factor: float = 1.0
    tau_adaptation: bool = True
    tau_min_ratio: float = 0.1
    orientation_target: str = "log"
    zero_displacement_tol: float = 1e-3
    ridge: float = 1e-10

    def __post_init__(self):
        if self.alpha_x is None:
            object.__setattr__(self, "alpha_x", math.log(100.0))
        n = self.n_basis
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2 or n > 2000:
            raise InvalidParameterError(f"n_basis must be an integer in 2..2000, got {n!r}")
        object.__setattr__(self, "n_basis", int(n))
        for k in ("alpha_z", "beta_z", "alpha_x", "gamma", "rho", "width_factor", "tau_min_ratio"):
            v = getattr(self, k)
            try:
                v = float(v)
            except (TypeError, ValueError) as e:
                raise InvalidParameterError(f"{k} must be a number, got {v!r}") from e
            if not np.isfinite(v) or v <= 0:
                raise InvalidParameterError(f"{k} must be > 0, got {v}")
            object.__setattr__(self, k, v)
        for k in ("zero_displacement_tol", "ridge"):
            v = float(getattr(self, k))
            if not np.isfinite(v) or v < 0:
                raise InvalidParameterError(f"{k} must be >= 0, got {v}")
            object.__setattr__(self, k, v)
        choices = {"spatial_scaling": ("diagonal", "rotation", "none"),
                   "basis": ("normalized", "plain"), "orientation_target": ("log", "omega")}
        for k, ok in choices.items():
            if getattr(self, k) not in ok:
                raise InvalidParameterError(f"{k} must be one of {ok}, got {getattr(self, k)!r}")
        object.__setattr__(self, "tau_adaptation", bool(self.tau_adaptation))

    @classmethod
    def names(cls):
        return [f.name for f in fields(cls)]


@dataclass
class Trajectory:
    """A rolled-out motion; time along axis 0 (SI units).

    Attributes: ``t`` (T,), ``position``, ``velocity``, ``acceleration`` (T, 3),
    ``orientation`` (T, 4) wxyz, ``angular_velocity``, ``angular_acceleration`` (T, 3)
    (None for position-only models), ``tau``, ``phase`` (T,), and the goal that was
    tracked: ``goal_position`` (T, 3), ``goal_orientation`` (T, 4) or None.
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    orientation: np.ndarray | None
    angular_velocity: np.ndarray | None
    angular_acceleration: np.ndarray | None
    tau: np.ndarray
    phase: np.ndarray
    goal_position: np.ndarray
    goal_orientation: np.ndarray | None = None

    @property
    def speed(self) -> np.ndarray:
        """``|p'(t)|``, m/s."""
        return np.linalg.norm(self.velocity, axis=1)

    @property
    def angular_speed(self) -> np.ndarray | None:
        """``|omega(t)|``, rad/s (None without orientation)."""
        return None if self.angular_velocity is None else np.linalg.norm(self.angular_velocity, axis=1)

    def final_position_error(self) -> float:
        return float(np.linalg.norm(self.position[-1] - self.goal_position[-1]))

    def final_orientation_error(self) -> float:
        if self.orientation is None:
            return 0.0
        return float(Q.angle_between(self.orientation[-1], self.goal_orientation[-1]))

    def to_csv(self, path) -> None:
        """Write the samples as CSV (atomically)."""
        import io
        from .io import atomic_write_text
        cols, names = [self.t[:, None], self.position, self.velocity], ["t", "x", "y", "z", "vx", "vy", "vz"]
        if self.orientation is not None:
            cols += [self.orientation, self.angular_velocity]
            names += ["qw", "qx", "qy", "qz", "wx", "wy", "wz"]
        cols += [self.tau[:, None], self.phase[:, None]]
        names += ["tau", "phase"]
        buf = io.StringIO()
        np.savetxt(buf, np.hstack(cols), delimiter=",", header=",".join(names), comments="", fmt="%.12g")
        atomic_write_text(path, buf.getvalue())


def _vec(name, v, n, default=None):
    if v is None:
        return None if default is None else np.array(default, dtype=float)
    try:
        a = np.array(v, dtype=float).reshape(-1)
    except (TypeError, ValueError) as e:
        raise InvalidInputError(f"{name} must be {n} numbers, got {v!r}") from e
    if a.size != n:
        raise InvalidInputError(f"{name} must have {n} values, got {a.size}")
    if not np.isfinite(a).all():
        raise InvalidInputError(f"{name} must be finite, got {a}")
    return a


def _unit_quat(name, q, default):
    q = _vec(name, q, 4, default)
    n = np.linalg.norm(q)
    if abs(n - 1.0) > 1e-2:
        raise InvalidInputError(f"{name} must be a unit quaternion [w, x, y, z], its norm is {n:.6g}")
    return q / n


class CompositeDMP:
    """A fitted composite (position + orientation) DMP. Create it with :func:`fit`.

    Attributes
    ----------
    params : DMPParams
    weights_position : (3, N); weights_orientation : (3, N) or None
    centers, widths : (N,) basis centres (in phase) and widths
    tau_d : demonstrated duration, s
    start_position, goal_position : (3,) of the demonstration; start_orientation, goal_orientation : (4,)
    mask_position, mask_orientation : (3,) 1 where that axis is spatially scaled
    fit_info : dict (method, seconds, forcing-term RMSE, ...)
    """

    def __init__(self, params: DMPParams, weights_position, weights_orientation, centers, widths,
                 tau_d, start_position, goal_position, start_orientation=None, goal_orientation=None,
                 mask_position=None, mask_orientation=None, fit_info=None):
        self.params = params
        self.weights_position = np.asarray(weights_position, float).reshape(3, params.n_basis)
        self.weights_orientation = (None if weights_orientation is None else
                                    np.asarray(weights_orientation, float).reshape(3, params.n_basis))
        self.centers = np.asarray(centers, float)
        self.widths = np.asarray(widths, float)
        self.tau_d = float(tau_d)
        self.start_position = np.asarray(start_position, float)
        self.goal_position = np.asarray(goal_position, float)
        self.start_orientation = None if start_orientation is None else np.asarray(start_orientation, float)
        self.goal_orientation = None if goal_orientation is None else np.asarray(goal_orientation, float)
        self.mask_position = (np.ones(3) if mask_position is None else np.asarray(mask_position, float))
        self.mask_orientation = (None if self.weights_orientation is None else
                                 (np.ones(3) if mask_orientation is None else np.asarray(mask_orientation, float)))
        self.fit_info = dict(fit_info or {})

    # ------------------------------------------------------------------ structure
    @property
    def has_orientation(self) -> bool:
        return self.weights_orientation is not None

    @property
    def structure(self) -> Structure:
        return Structure(self.params.n_basis, self.has_orientation, self.params.spatial_scaling,
                         self.params.basis)

    @property
    def symbolic(self):
        """The :class:`cdmp.model.SymbolicModel` of this model's structure."""
        return build(self.structure)

    def demo_displacement(self):
        """``g_d - p_0d`` and (with orientation) ``2 log(q_gd * conj(q_0d))``."""
        dp = self.goal_position - self.start_position
        if not self.has_orientation:
            return dp, None
        key = (self.goal_orientation.tobytes(), self.start_orientation.tobytes())
        memo = getattr(self, "_do_memo", None)
        if memo is None or memo[0] != key:     # the quaternion log costs more than a rollout's setup
            memo = self._do_memo = (key, Q.log_error(self.goal_orientation, self.start_orientation))
        return dp, memo[1].copy()

    def param_vector(self, start_position=None, start_orientation=None, time_scale=1.0,
                     weights_position=None, weights_orientation=None) -> np.ndarray:
        """The flat parameter vector ``P`` of :mod:`cdmp.model` for a run from the given start."""
        k = float(time_scale)
        if not np.isfinite(k) or k <= 0:
            raise InvalidParameterError(f"time_scale (kappa) must be > 0, got {time_scale}")
        pr = self.params
        dp, do = self.demo_displacement()
        v = dict(centers=self.centers, widths=self.widths,
                 w_p=(self.weights_position if weights_position is None else weights_position),
                 alpha_z=pr.alpha_z, beta_z=pr.beta_z, alpha_x=pr.alpha_x, gamma=pr.gamma, rho=pr.rho,
                 tau_d=self.tau_d, kappa=k, tau_min_ratio=pr.tau_min_ratio,
                 adapt=1.0 if pr.tau_adaptation else 0.0,
                 p0=self.start_position if start_position is None else start_position,
                 dp_d=dp, mask_p=self.mask_position)
        if self.has_orientation:
            v.update(w_o=(self.weights_orientation if weights_orientation is None else weights_orientation),
                     q0=self.start_orientation if start_orientation is None else start_orientation,
                     do_d=do, mask_o=self.mask_orientation)
        return self.symbolic.layout.pack(**v)

    def compiled(self, name: str):
        """Compiled (cached) callable of a symbolic function: ``"step"``, ``"init_state"``, ...
        or ``"roll"`` for the rollout chunk."""
        key = (self.structure, name)
        if key not in _COMPILED:
            sym = self.symbolic
            if name == "roll":
                fn = sym.rollout_chunk(CHUNK)
            elif name == "basis_batch":
                fn = sym.basis_chunk(CHUNK)
            else:
                fn = getattr(sym, name)
            _COMPILED[key] = compile_function(fn)
        return _COMPILED[key]

    # ------------------------------------------------------------------ rollout
    def goal_sequence(self, t, goal_position, goal_orientation, goal_velocity, goal_angular_velocity,
                      goal_motion_duration, dt):
        """Goal inputs ``U`` (n_goal, T) at times ``t`` for a goal moving at constant velocity
        for ``goal_motion_duration`` s, then still. The velocity of the step that crosses the
        stop is the average over that step, so ``g[k+1] = g[k] + g'[k] dt`` exactly."""
        T = t.shape[0]
        U = np.empty((self.structure.n_goal, T))
        if not (np.any(goal_velocity != 0) or
                (self.has_orientation and np.any(goal_angular_velocity != 0))):
            U[0:3] = goal_position[:, None]            # a goal at rest: constant columns
            U[3:6] = 0.0
            if self.has_orientation:
                U[6:10] = goal_orientation[:, None]
                U[10:13] = 0.0
            return U
        tm = np.inf if goal_motion_duration is None else float(goal_motion_duration)
        frac = np.clip((tm - t) / dt, 0.0, 1.0)
        moved = np.minimum(t, tm)
        U[0:3] = (goal_position[:, None] + goal_velocity[:, None] * moved)
        U[3:6] = goal_velocity[:, None] * frac
        if self.has_orientation:
            U[6:10] = Q.multiply(Q.from_rotation_vector(goal_angular_velocity[None, :] * moved[:, None]),
                                 goal_orientation[None, :]).T
            U[10:13] = goal_angular_velocity[:, None] * frac
        return U

    def rollout(self, start_position=None, start_orientation=None, goal_position=None,
                goal_orientation=None, time_scale=1.0, goal_velocity=None, goal_angular_velocity=None,
                goal_motion_duration=None, duration=None, dt=0.001, start_velocity=None,
                start_angular_velocity=None) -> Trajectory:
        """Roll the DMP out from a start pose toward a (possibly moving) goal.

        Parameters
        ----------
        start_position, goal_position : (3,) m; default the demonstration's
        start_orientation, goal_orientation : (4,) wxyz; default the demonstration's
        time_scale : kappa (2 = twice as slow)
        goal_velocity : (3,) m/s, goal_angular_velocity : (3,) rad/s (world frame): the goal
            moves at these for ``goal_motion_duration`` s (None: the whole rollout), then stops
        duration : s; default ``time_scale * tau_d`` plus ``goal_motion_duration`` when the goal moves
        dt : s, integration step (RK4) and output spacing
        start_velocity, start_angular_velocity : initial twist (None: at rest)

        Returns
        -------
        Trajectory with ``round(duration/dt) + 1`` samples.
        """
        ori = self.has_orientation
        p0 = _vec("start_position", start_position, 3, self.start_position)
        g = _vec("goal_position", goal_position, 3, self.goal_position)
        gd = _vec("goal_velocity", goal_velocity, 3, np.zeros(3))
        v0 = _vec("start_velocity", start_velocity, 3, np.zeros(3))
        if ori:
            q0 = _unit_quat("start_orientation", start_orientation, self.start_orientation)
            qg = _unit_quat("goal_orientation", goal_orientation, self.goal_orientation)
            wg = _vec("goal_angular_velocity", goal_angular_velocity, 3, np.zeros(3))
            w0 = _vec("start_angular_velocity", start_angular_velocity, 3, np.zeros(3))
        else:
            for nm, val in (("start_orientation", start_orientation), ("goal_orientation", goal_orientation),
                            ("goal_angular_velocity", goal_angular_velocity),
                            ("start_angular_velocity", start_angular_velocity)):
                if val is not None:
                    raise InvalidInputError(f"{nm} given, but this is a position-only model")
            q0 = qg = wg = w0 = None
        try:
            time_scale = float(time_scale)
            dt = float(dt)
        except (TypeError, ValueError) as e:
            raise InvalidParameterError(f"time_scale and dt must be numbers: {e}") from e
        if not np.isfinite(time_scale) or time_scale <= 0:
            raise InvalidParameterError(f"time_scale (kappa) must be > 0, got {time_scale}")
        if not np.isfinite(dt) or dt <= 0:
            raise InvalidParameterError(f"dt must be > 0 s, got {dt}")
        moving = (np.any(gd != 0) or (ori and np.any(wg != 0)))
        if goal_motion_duration is not None:
            goal_motion_duration = float(goal_motion_duration)
            if not np.isfinite(goal_motion_duration) or goal_motion_duration < 0:
                raise InvalidParameterError(
                    f"goal_motion_duration must be >= 0 s, got {goal_motion_duration}")
        if duration is None:
            duration = float(time_scale) * self.tau_d
            if moving and goal_motion_duration is not None:
                duration += goal_motion_duration
        duration = float(duration)
        if not np.isfinite(duration) or duration <= 0:
            raise InvalidParameterError(f"duration must be > 0 s, got {duration}")
        n = int(round(duration / dt)) + 1
        if n > MAX_ROLLOUT_STEPS:
            raise InvalidParameterError(f"{n} steps (duration/dt) exceed {MAX_ROLLOUT_STEPS}; raise dt")
        t = np.arange(n) * dt
        P = self.param_vector(p0, q0, time_scale)
        U = self.goal_sequence(t, g, qg, gd, wg, goal_motion_duration, dt)
        pose0 = p0 if not ori else np.concatenate([p0, q0])
        twist0 = v0 if not ori else np.concatenate([v0, w0])
        (s,) = self.compiled("init_state")(pose0, twist0, U[:, 0], P)
        Y, _ = self.roll(s, U, dt, P)
        if not np.isfinite(Y).all():
            raise InvalidInputError("the rollout diverged (non-finite values); check dt and the gains")
        return self._trajectory(t, Y, U)

    def roll(self, s, U, dt, P, states: bool = False):
        """Run the compiled RK4 step over the goal inputs ``U`` from the state ``s``.

        Parameters
        ----------
        s : (n_state,) DMP state (e.g. from ``compiled("init_state")``)
        U : (n_goal, T) goal inputs per step (see :meth:`goal_sequence`)
        dt : s; P : parameter vector (:meth:`param_vector`)

        Returns
        -------
        Y : (n_out, T) outputs at the state before each step; s_last : (n_state,) the state
        after the last step; with ``states=True`` also S : (n_state, T), the state before each
        step. One compiled call per :data:`CHUNK` steps.
        """
        n = U.shape[1]
        st = self.structure
        n_pad = -(-n // CHUNK) * CHUNK
        # Fortran-ordered buffers: every chunk's columns are one contiguous block, so the
        # compiled code reads its inputs and writes its outputs in place (no copies).
        Up = np.empty((st.n_goal, n_pad), order="F")
        Up[:, :n] = U
        Up[:, n:] = U[:, -1:]
        Y = np.empty((st.n_out, n_pad), order="F")
        Sn = np.empty((st.n_state, n_pad), order="F")
        roll = self.compiled("roll")
        s0 = np.array(s, dtype=float).ravel()
        dtv = np.array([float(dt)])
        P = np.ascontiguousarray(P, dtype=float)
        x = s0
        for a in range(0, n_pad, CHUNK):
            roll.call_into((x, Up[:, a:a + CHUNK], dtv, P), (Sn[:, a:a + CHUNK], Y[:, a:a + CHUNK]))
            x = Sn[:, a + CHUNK - 1]
        s = Sn[:, n - 1].copy()
        Y = Y[:, :n]
        if states:
            S = np.empty((st.n_state, n), order="F")
            S[:, 0] = s0
            S[:, 1:] = Sn[:, : n - 1]
        return (Y, s, S) if states else (Y, s)

    def _trajectory(self, t, Y, U) -> Trajectory:
        ori = self.has_orientation
        sl = OUTPUT_NAMES(ori)
        get = lambda k: Y[sl[k][0]:sl[k][1]].T.copy()  # noqa: E731
        return Trajectory(t=t, position=get("position"), velocity=get("velocity"),
                          acceleration=get("acceleration"),
                          orientation=get("orientation") if ori else None,
                          angular_velocity=get("angular_velocity") if ori else None,
                          angular_acceleration=get("angular_acceleration") if ori else None,
                          tau=Y[sl["tau"][0]].copy(), phase=Y[sl["phase"][0]].copy(),
                          goal_position=U[0:3].T.copy(),
                          goal_orientation=U[6:10].T.copy() if ori else None)

    # ------------------------------------------------------------------ forcing terms
    def phase(self, t, time_scale=1.0):
        """Phase ``x(t) = exp(-alpha_x t / (kappa tau_d))`` for a fixed tau."""
        return np.exp(-self.params.alpha_x * np.asarray(t, float) / (time_scale * self.tau_d))

    def basis_matrix(self, x) -> np.ndarray:
        """``Phi[k, i] = phi_i(x_k)`` from the symbolic model's basis, (T, N)."""
        x = np.asarray(x, float).ravel()
        n = x.size
        n_pad = -(-n // CHUNK) * CHUNK
        xp = np.zeros(n_pad)
        xp[:n] = x
        P = np.ascontiguousarray(self.param_vector())
        f = self.compiled("basis_batch")
        out = np.empty((self.params.n_basis, n_pad), order="F")   # chunks written in place
        for a in range(0, n_pad, CHUNK):
            f.call_into((xp[a:a + CHUNK], P), (out[:, a:a + CHUNK],))
        return out[:, :n].T                                      # (T, N), C-contiguous

    def forcing(self, x):
        """Learned forcing terms at phases ``x``: ``f_p`` (T, 3), ``f_o`` (T, 3) or None."""
        Phi = self.basis_matrix(x)
        fo = None if not self.has_orientation else Phi @ self.weights_orientation.T
        return Phi @ self.weights_position.T, fo

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict:
        d = {"format": FORMAT, "version": VERSION, "params": asdict(self.params),
             "tau_d": self.tau_d, "centers": self.centers.tolist(), "widths": self.widths.tolist(),
             "weights_position": self.weights_position.tolist(),
             "weights_orientation": None if not self.has_orientation else self.weights_orientation.tolist(),
             "start_position": self.start_position.tolist(), "goal_position": self.goal_position.tolist(),
             "start_orientation": None if not self.has_orientation else self.start_orientation.tolist(),
             "goal_orientation": None if not self.has_orientation else self.goal_orientation.tolist(),
             "mask_position": self.mask_position.tolist(),
             "mask_orientation": None if not self.has_orientation else self.mask_orientation.tolist(),
             "fit_info": _jsonable(self.fit_info)}
        return d

    def save(self, path) -> None:
        """Write the model as versioned JSON, atomically."""
        from .io import atomic_write_json
        atomic_write_json(path, self.to_dict())

    @classmethod
    def from_dict(cls, d, source="model") -> "CompositeDMP":
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise ModelFileError(f"{source}: not a cdmp model file (format must be {FORMAT!r})")
        if d.get("version") != VERSION:
            raise ModelFileError(f"{source}: schema version {d.get('version')!r}, this cdmp reads "
                                 f"version {VERSION}; refit the model or upgrade cdmp")
        try:
            unknown = set(d["params"]) - set(DMPParams.names())
            if unknown:
                raise ModelFileError(f"{source}: unknown parameter(s) {sorted(unknown)}")
            params = DMPParams(**d["params"])
            N = params.n_basis
            ori = d["weights_orientation"] is not None
            arr = lambda k, shape: _checked(source, k, d[k], shape)  # noqa: E731
            m = cls(params, arr("weights_position", (3, N)),
                    arr("weights_orientation", (3, N)) if ori else None,
                    arr("centers", (N,)), arr("widths", (N,)), float(d["tau_d"]),
                    arr("start_position", (3,)), arr("goal_position", (3,)),
                    arr("start_orientation", (4,)) if ori else None,
                    arr("goal_orientation", (4,)) if ori else None,
                    arr("mask_position", (3,)), arr("mask_orientation", (3,)) if ori else None,
                    d.get("fit_info") or {})
        except KeyError as e:
            raise ModelFileError(f"{source}: missing field {e}") from e
        except (InvalidParameterError, TypeError, ValueError) as e:
            raise ModelFileError(f"{source}: invalid content: {e}") from e
        if not (np.isfinite(m.tau_d) and m.tau_d > 0):
            raise ModelFileError(f"{source}: tau_d must be > 0")
        return m

    @classmethod
    def load(cls, path) -> "CompositeDMP":
        """Read a model written by :meth:`save`; validates format, version, shapes and values."""
        try:
            with open(os.fspath(path), "r", encoding="utf-8") as f:
                text = f.read(256 * 1024 * 1024 + 1)
        except FileNotFoundError as e:
            raise ModelFileError(f"{path}: no such file") from e
        except (OSError, UnicodeDecodeError) as e:
            raise ModelFileError(f"{path}: cannot read: {e}") from e
        if len(text) > 256 * 1024 * 1024:
            raise ModelFileError(f"{path}: larger than 256 MiB; not a cdmp model")
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise ModelFileError(f"{path}: not valid JSON (truncated?): {e}") from e
        return cls.from_dict(d, source=str(path))

    def __repr__(self):
        kind = "composite" if self.has_orientation else "position-only"
        return (f"CompositeDMP({kind}, N={self.params.n_basis}, tau_d={self.tau_d:g} s, "
                f"fit={self.fit_info.get('method', '?')})")


def _checked(source, key, value, shape):
    a = np.asarray(value, dtype=float)
    if a.shape != shape:
        raise ModelFileError(f"{source}: {key} has shape {a.shape}, expected {shape}")
    if not np.isfinite(a).all():
        raise ModelFileError(f"{source}: {key} has non-finite values")
    return a



def basis_layout(params: DMPParams):
    """Centres ``c_i = exp(-alpha_x (i-1)/(N-1))`` and widths from neighbour spacing."""
    N = params.n_basis
    c = np.exp(-params.alpha_x * np.arange(N) / (N - 1))
    dc = np.abs(np.diff(c))
    h = params.width_factor / np.concatenate([dc, dc[-1:]]) ** 2
    return c, h


def _scaling_mask(disp, tol):
    return (np.abs(disp) >= tol).astype(float)


def forcing_targets(model: CompositeDMP, demo: Demonstration):
    """Phases and forcing-term targets of a demonstration (paper eqs. 27-28, signs of DESIGN §1).

    Returns
    -------
    x : (T,) phases; F_p : (T, 3); F_o : (T, 3) or None
    """
    pr = model.params
    t = demo.t - demo.t[0]
    tau = model.tau_d
    x = np.exp(-pr.alpha_x * t / tau)
    S = model.compiled("scaling_demo")(model.param_vector())
    Spd, Sod = np.asarray(S[0]), np.asarray(S[1])
    g = model.goal_position
    rhs = tau**2 * demo.acceleration - pr.alpha_z * (pr.beta_z * (g - demo.position) - tau * demo.velocity)
    F_p = np.linalg.solve(Spd, rhs.T).T
    F_o = None
    if model.has_orientation:
        e, de, dde = demo.orientation_error(model.goal_orientation)
        if pr.orientation_target == "omega":
            de, dde = -demo.angular_velocity, -demo.angular_acceleration
        rhs_o = -(tau**2 * dde + pr.alpha_z * (pr.beta_z * e + tau * de))
        F_o = np.linalg.solve(Sod, rhs_o.T).T
    return x, F_p, F_o


def _fit_lstsq(Phi, F, ridge):
    A = Phi.T @ Phi
    lam = ridge * np.trace(A) / A.shape[0]
    return np.linalg.solve(A + lam * np.eye(A.shape[0]), Phi.T @ F).T    # (D, N)


def _fit_gd(Phi, F, lr, epochs, momentum=0.9):
    """The paper's RBFNN gradient descent on the eq. 29 error (full batch, Nesterov momentum).

    Minimises ``E(w) = 1/(2T) sum_k (f_d,k - w.phi_k)^2`` per degree of freedom with
    ``epochs`` gradient steps of size ``lr / L`` and Nesterov momentum, in Jacobi-scaled
    weights (each basis column scaled to unit mean square: the phase gate makes the late
    columns ~x² smaller, which would otherwise stall plain gradient descent). ``L`` is the
    largest eigenvalue of the scaled ``Phi^T Phi / T``, so the paper's rates 0.1 / 0.15 are
    stable for any N. Each epoch uses every sample once.
    """
    T, N = Phi.shape
    d = 1.0 / np.sqrt(np.maximum(np.einsum("ij,ij->j", Phi, Phi) / T, 1e-300))
    Ps = Phi * d                                        # Jacobi-scaled basis: unit diagonal
    A = Ps.T @ Ps / T
    B = F.T @ Ps / T                                    # (D, N)
    L = float(np.linalg.eigvalsh(A)[-1])
    step = np.asarray(lr, float).reshape(-1, 1) / L
    W = np.zeros((F.shape[1], N))
    V = np.zeros_like(W)
    for _ in range(int(epochs)):
        look = W + momentum * V
        V = momentum * V - step * (look @ A - B)
        W = W + V
    return W * d


def fit(demo: Demonstration, n_basis: int = 10, method: str = "lstsq", limits=None, time_scale=1.0,
        envelope=None, *, objective: str = "forcing", end_weight: float = 0.0, epochs: int = 300,
        lr_position: float = 0.1, lr_orientation: float = 0.15, nlp_options: dict | None = None,
        **dmp_params) -> CompositeDMP:
    """Fit a composite DMP to one demonstration.

    Parameters
    ----------
    demo : Demonstration (position-only demonstrations give a position-only model)
    n_basis : N basis functions per degree of freedom
    method : ``"lstsq"`` (ridge-regularised batch regression of the forcing targets, the
        default), ``"gd"`` (the paper's RBFNN gradient descent, ``epochs`` sweeps with learning
        rates ``lr_position`` = lambda_1 and ``lr_orientation`` = lambda_2) or ``"nlp"``
        (constrained fit: ``limits`` hold at ``time_scale`` and over ``envelope``; see
        :mod:`cdmp.constrained`)
    objective : for ``lstsq``: ``"forcing"`` (the paper's eqs. 27-28: regress the forcing
        targets, the default) or ``"trajectory"`` (the weights whose rollout, started like the
        demonstration, reproduces it best in the least-squares sense; exact, since that
        rollout is linear in the weights; see :mod:`cdmp.trajectory_fit`)
    end_weight : ``objective="trajectory"``: extra weight of the final sample as a share of
        all samples (0, the default: plain least squares; 0.1-1 pulls the pose at ``tau_d``
        onto the demonstration's end at a few per cent more RMSE)
    nlp_options : dict of keyword options of :func:`cdmp.constrained.fit_constrained` for
        ``method="nlp"`` (``dt``, ``horizon``, ``trajectory_weight``, ``norm``, ``solver``, ...)
    **dmp_params : fields of :class:`DMPParams` (alpha_z, beta_z, gamma, rho, ...)

    Returns
    -------
    CompositeDMP, with ``fit_info`` holding the method, time and forcing-term RMSE.
    """
    t0 = time.perf_counter()
    if not isinstance(demo, Demonstration):
        raise InvalidParameterError(f"demo must be a cdmp.Demonstration, got {type(demo).__name__}")
    unknown = set(dmp_params) - set(DMPParams.names())
    if unknown:
        raise InvalidParameterError(f"unknown DMP parameter(s) {sorted(unknown)}; "
                                    f"valid: {sorted(DMPParams.names())}")
    params = DMPParams(n_basis=n_basis, **dmp_params)
    if method not in ("lstsq", "gd", "nlp"):
        raise InvalidParameterError(f"method must be 'lstsq', 'gd' or 'nlp', got {method!r}")
    if objective not in ("forcing", "trajectory"):
        raise InvalidParameterError(f"objective must be 'forcing' or 'trajectory', got {objective!r}")
    if objective == "trajectory" and method != "lstsq":
        raise InvalidParameterError(
            f"objective='trajectory' is a form of method='lstsq', not of {method!r}; "
            "use method='lstsq' (nlp takes a trajectory term through nlp_options)")
    if demo.n_samples < params.n_basis:
        raise InvalidParameterError(
            f"{demo.n_samples} samples cannot determine {params.n_basis} basis functions; "
            "use fewer basis functions or a denser demonstration")
    c, h = basis_layout(params)
    ori = demo.has_orientation
    p0, g = demo.position[0], demo.position[-1]
    q0 = demo.orientation[0] if ori else None
    qg = demo.orientation[-1] if ori else None
    N = params.n_basis
    model = CompositeDMP(params, np.zeros((3, N)), np.zeros((3, N)) if ori else None, c, h,
                         demo.duration, p0, g, q0, qg,
                         _scaling_mask(g - p0, params.zero_displacement_tol),
                         _scaling_mask(Q.log_error(qg, q0), params.zero_displacement_tol) if ori else None)
    x, F_p, F_o = forcing_targets(model, demo)
    Phi = model.basis_matrix(x)
    F = F_p if not ori else np.hstack([F_p, F_o])
    if method == "gd":
        for name, v in (("epochs", epochs), ("lr_position", lr_position), ("lr_orientation", lr_orientation)):
            if not (np.isfinite(v) and v > 0):
                raise InvalidParameterError(f"{name} must be > 0, got {v}")
        lr = [lr_position] * 3 + ([lr_orientation] * 3 if ori else [])
        W = _fit_gd(Phi, F, lr, int(epochs))
    elif objective == "trajectory":
        from .trajectory_fit import fit_trajectory_weights
        if not (np.isfinite(end_weight) and end_weight >= 0):
            raise InvalidParameterError(f"end_weight must be >= 0, got {end_weight}")
        W_p, W_o, traj_info = fit_trajectory_weights(model, demo, params.ridge, Phi, float(end_weight))
        W = W_p if not ori else np.vstack([W_p, W_o])
    else:
        W = _fit_lstsq(Phi, F, params.ridge)
    model.weights_position = W[:3]
    if ori:
        model.weights_orientation = W[3:]
    resid = F - Phi @ W.T
    info = {"method": method, "objective": objective if method == "lstsq" else "forcing",
            "n_samples": demo.n_samples,
            "forcing_rmse_position": float(np.sqrt(np.mean(resid[:, :3] ** 2))),
            "forcing_rmse_orientation": float(np.sqrt(np.mean(resid[:, 3:] ** 2))) if ori else None}
    if method == "gd":
        info.update(epochs=int(epochs), lr_position=lr_position, lr_orientation=lr_orientation)
    if objective == "trajectory":
        info.update(traj_info)
    model.fit_info = info
    if method == "nlp":
        from .constrained import fit_constrained
        model = fit_constrained(model, demo, limits=limits, time_scale=time_scale, envelope=envelope,
                                **(nlp_options or {}))
    model.fit_info["seconds"] = time.perf_counter() - t0
    return model

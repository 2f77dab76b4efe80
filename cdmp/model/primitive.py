"""The composite DMP object: parameters, weights, compiled rollouts and its model file.

:class:`CompositeDMP` holds what :func:`cdmp.fit` learned; :meth:`CompositeDMP.rollout`
replays it toward new, possibly moving goals as one compiled CasADi call per chunk of
steps (no per-step Python loop), evaluating the functions of the one symbolic model in
:mod:`cdmp.model.symbolic`.
"""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import numpy.typing as npt

from .. import quaternion as Q
from ..errors import InvalidInputError, InvalidParameterError, ModelFileError
from ..io import MiB, PathLike, atomic_write_json, jsonable, read_text
from ..validate import UNIT_TOL, number, unit_quaternion, vector
from .compiled import CompiledFunction, compile_function
from .layout import Structure
from .params import LEGACY_DEFAULTS, DMPParams
from .symbolic import SymbolicModel, build
from .trajectory import Trajectory

__all__ = ["CompositeDMP", "FORMAT", "VERSION", "MODEL_MARKER", "CHUNK", "MAX_ROLLOUT_STEPS"]

FORMAT = "cdmp.CompositeDMP"
VERSION = 1
#: Bytes every model file written by :meth:`CompositeDMP.save` starts with (after ``{``).
MODEL_MARKER = b'"format": "cdmp.CompositeDMP"'
CHUNK = 256                 # steps per compiled rollout call
SHORT_CHUNK = 32            # ... of the short one (a plan made a share per control step)
MAX_ROLLOUT_STEPS = 20_000_000
MAX_MODEL_BYTES = 16 * MiB
_COMPILED: dict = {}        # (Structure, function name) -> CompiledFunction, per process
_STRUCTURES: dict = {}      # its fields -> one Structure (whose layouts are cached per instance)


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
    weight_covariance : (D, D) or None; D = 3N (position-only) or 6N. The covariance of the
        per-demonstration weights of a fit to several demonstrations (:mod:`cdmp.fitting.multi`),
        over :meth:`weight_vector`; None for a model fitted to one demonstration. Model files
        store it as a factor (``weight_covariance_factor``, :func:`cdmp.model.distribution.covariance_factor`)
    """

    def __init__(self, params: DMPParams, weights_position: npt.ArrayLike,
                 weights_orientation: npt.ArrayLike | None, centers: npt.ArrayLike, widths: npt.ArrayLike,
                 tau_d: float, start_position: npt.ArrayLike, goal_position: npt.ArrayLike,
                 start_orientation: npt.ArrayLike | None = None, goal_orientation: npt.ArrayLike | None = None,
                 mask_position: npt.ArrayLike | None = None, mask_orientation: npt.ArrayLike | None = None,
                 fit_info: dict | None = None, weight_covariance: npt.ArrayLike | None = None):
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
        self.weight_covariance = None if weight_covariance is None else np.asarray(weight_covariance, float)

    # ------------------------------------------------------------------ structure
    @property
    def has_orientation(self) -> bool:
        return self.weights_orientation is not None

    @property
    def structure(self) -> Structure:
        pr = self.params
        key = (pr.n_basis, self.has_orientation, pr.spatial_scaling, pr.basis, bool(pr.goal_filter > 0))
        st = _STRUCTURES.get(key)
        if st is None:          # (one instance per structure: its layouts are built once, not per call)
            st = _STRUCTURES[key] = Structure(*key)
        return st

    @property
    def symbolic(self) -> SymbolicModel:
        """The :class:`cdmp.model.SymbolicModel` of this model's structure."""
        return build(self.structure)

    def demo_displacement(self) -> tuple[np.ndarray, np.ndarray | None]:
        """``g_d - p_0d`` and (with orientation) ``2 log(q_gd * conj(q_0d))``."""
        dp = self.goal_position - self.start_position
        if not self.has_orientation:
            return dp, None
        key = (self.goal_orientation.tobytes(), self.start_orientation.tobytes())
        memo = getattr(self, "_do_memo", None)
        if memo is None or memo[0] != key:     # the quaternion log costs more than a rollout's setup
            memo = self._do_memo = (key, Q.log_error(self.goal_orientation, self.start_orientation))
        return dp, memo[1].copy()

    def param_vector(self, start_position: npt.ArrayLike | None = None,
                     start_orientation: npt.ArrayLike | None = None, time_scale: float = 1.0,
                     weights_position: npt.ArrayLike | None = None,
                     weights_orientation: npt.ArrayLike | None = None) -> np.ndarray:
        """The flat parameter vector ``P`` of :mod:`cdmp.model` for a run from the given start."""
        k = number(time_scale, "time_scale (kappa)", positive=True)
        pr = self.params
        dp, do = self.demo_displacement()
        v = dict(centers=self.centers, widths=self.widths,
                 w_p=(self.weights_position if weights_position is None else weights_position),
                 alpha_z=pr.alpha_z, beta_z=pr.beta_z, alpha_x=pr.alpha_x, gamma=pr.gamma, rho=pr.rho,
                 tau_d=self.tau_d, kappa=k, tau_min_ratio=pr.tau_min_ratio,
                 tau_max_ratio=pr.tau_max_ratio,
                 adapt=1.0 if pr.tau_adaptation else 0.0, x_end=pr.x_end, goal_filter=pr.goal_filter,
                 ref_initial=1.0 if pr.tau_reference == "initial" else 0.0,
                 p0=self.start_position if start_position is None else start_position,
                 dp_d=dp, mask_p=self.mask_position)
        if self.has_orientation:
            v.update(w_o=(self.weights_orientation if weights_orientation is None else weights_orientation),
                     q0=self.start_orientation if start_orientation is None else start_orientation,
                     do_d=do, mask_o=self.mask_orientation)
        return self.structure.params.pack(**v)

    def compiled(self, name: str) -> CompiledFunction:
        """Compiled (cached) callable of a symbolic function: ``"step"``, ``"init_state"``, ...
        or ``"roll"`` for the rollout chunk (``"roll_short"``: :data:`SHORT_CHUNK` steps)."""
        key = (self.structure, name)
        if key not in _COMPILED:
            sym = self.symbolic
            if name == "roll":
                fn = sym.rollout_chunk(CHUNK)
            elif name == "roll_short":
                fn = sym.rollout_chunk(SHORT_CHUNK)
            elif name == "basis_batch":
                fn = sym.basis_chunk(CHUNK)
            else:
                fn = getattr(sym, name)
            _COMPILED[key] = compile_function(fn)
        return _COMPILED[key]

    # ------------------------------------------------------------------ weight distribution
    def weight_vector(self) -> np.ndarray:
        """The weights as one vector ``[weights_position.ravel(), weights_orientation.ravel()]``
        (the order of :attr:`weight_covariance`), (3N,) or (6N,)."""
        parts = [self.weights_position.ravel()]
        if self.has_orientation:
            parts.append(self.weights_orientation.ravel())
        return np.concatenate(parts)

    def with_weights(self, w: npt.ArrayLike) -> CompositeDMP:
        """A copy of this model with the weight vector ``w`` (layout of :meth:`weight_vector`)
        and no covariance."""
        N = self.params.n_basis
        w = np.asarray(w, float).ravel()
        if w.shape != (3 * N * (2 if self.has_orientation else 1),):
            raise InvalidInputError(f"weight vector has {w.size} entries, this model takes "
                                    f"{3 * N * (2 if self.has_orientation else 1)}")
        return CompositeDMP(self.params, w[:3 * N], w[3 * N:] if self.has_orientation else None,
                            self.centers, self.widths, self.tau_d, self.start_position,
                            self.goal_position, self.start_orientation, self.goal_orientation,
                            self.mask_position, self.mask_orientation, dict(self.fit_info))

    def sample(self, n: int, rng: np.random.Generator | int | None = None) -> list[CompositeDMP]:
        """``n`` models whose weights are drawn from ``N(weights, weight_covariance)``
        (:func:`cdmp.model.distribution.sample_models`; rng: a numpy Generator or a seed).
        Raises InvalidParameterError for a model fitted to one demonstration (no covariance)."""
        from .distribution import sample_models
        return sample_models(self, n, rng)

    # ------------------------------------------------------------------ rollout
    def goal_sequence(self, t: np.ndarray, goal_position: np.ndarray, goal_orientation: np.ndarray | None,
                      goal_velocity: np.ndarray, goal_angular_velocity: np.ndarray | None,
                      goal_motion_duration: float | None, dt: float) -> np.ndarray:
        """Goal inputs ``U`` (n_goal, T) at times ``t`` for a goal moving at constant velocity
        for ``goal_motion_duration`` s, then still. The velocity of the step that crosses the
        stop is the average over that step, so ``g[k+1] = g[k] + g'[k] dt`` exactly."""
        T = t.shape[0]
        G = self.structure.goal
        U = np.empty((G.size, T))
        if not (np.any(goal_velocity != 0) or
                (self.has_orientation and np.any(goal_angular_velocity != 0))):
            U[G["position"]] = goal_position[:, None]            # a goal at rest: constant columns
            U[G["velocity"]] = 0.0
            if self.has_orientation:
                U[G["orientation"]] = goal_orientation[:, None]
                U[G["angular_velocity"]] = 0.0
            return U
        tm = np.inf if goal_motion_duration is None else float(goal_motion_duration)
        frac = np.clip((tm - t) / dt, 0.0, 1.0)
        moved = np.minimum(t, tm)
        U[G["position"]] = (goal_position[:, None] + goal_velocity[:, None] * moved)
        U[G["velocity"]] = goal_velocity[:, None] * frac
        if self.has_orientation:
            U[G["orientation"]] = Q.multiply(Q.from_rotation_vector(goal_angular_velocity[None, :] * moved[:, None]),
                                 goal_orientation[None, :]).T
            U[G["angular_velocity"]] = goal_angular_velocity[:, None] * frac
        return U

    def rollout_task(self, start_position: npt.ArrayLike | None = None, start_orientation: npt.ArrayLike | None = None,
                     goal_position: npt.ArrayLike | None = None, goal_orientation: npt.ArrayLike | None = None,
                     time_scale: float = 1.0, goal_velocity: npt.ArrayLike | None = None,
                     goal_angular_velocity: npt.ArrayLike | None = None, goal_motion_duration: float | None = None,
                     duration: float | None = None, dt: float = 0.001, start_velocity: npt.ArrayLike | None = None,
                     start_angular_velocity: npt.ArrayLike | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """What :meth:`rollout` rolls out, validated as it validates it: ``(t, P, U, s0)`` -- the
        sample times, the parameter vector, the goal inputs and the initial state (for
        :meth:`roll`, or a rollout that continues an earlier one of the same beginning)."""
        ori = self.has_orientation
        p0 = vector(start_position, 3, "start_position", self.start_position)
        g = vector(goal_position, 3, "goal_position", self.goal_position)
        gd = vector(goal_velocity, 3, "goal_velocity", np.zeros(3))
        v0 = vector(start_velocity, 3, "start_velocity", np.zeros(3))
        if ori:
            q0 = unit_quaternion(start_orientation, "start_orientation", self.start_orientation)
            qg = unit_quaternion(goal_orientation, "goal_orientation", self.goal_orientation)
            wg = vector(goal_angular_velocity, 3, "goal_angular_velocity", np.zeros(3))
            w0 = vector(start_angular_velocity, 3, "start_angular_velocity", np.zeros(3))
        else:
            for nm, val in (("start_orientation", start_orientation), ("goal_orientation", goal_orientation),
                            ("goal_angular_velocity", goal_angular_velocity),
                            ("start_angular_velocity", start_angular_velocity)):
                if val is not None:
                    raise InvalidInputError(f"{nm} given, but this is a position-only model")
            q0 = qg = wg = w0 = None
        time_scale = number(time_scale, "time_scale (kappa)", positive=True)
        dt = number(dt, "dt", positive=True, unit="s")
        moving = (np.any(gd != 0) or (ori and np.any(wg != 0)))
        if goal_motion_duration is not None:
            goal_motion_duration = number(goal_motion_duration, "goal_motion_duration", nonneg=True, unit="s")
        if duration is None:
            duration = float(time_scale) * self.tau_d
            if moving and goal_motion_duration is not None:
                duration += goal_motion_duration
        duration = number(duration, "duration", positive=True, unit="s")
        n = int(round(duration / dt)) + 1
        if n < 2:
            raise InvalidParameterError(f"duration {duration:g} s is shorter than one step (dt = {dt:g} s); "
                                        "give a duration of at least dt")
        if n > MAX_ROLLOUT_STEPS:
            raise InvalidParameterError(f"{n} steps (duration/dt) exceed {MAX_ROLLOUT_STEPS}; raise dt")
        t = np.arange(n) * dt
        P = self.param_vector(p0, q0, time_scale)
        U = self.goal_sequence(t, g, qg, gd, wg, goal_motion_duration, dt)
        pose0 = p0 if not ori else np.concatenate([p0, q0])
        twist0 = v0 if not ori else np.concatenate([v0, w0])
        (s,) = self.compiled("init_state")(pose0, twist0, U[:, 0], P)
        return t, P, U, s

    def rollout(self, start_position: npt.ArrayLike | None = None, start_orientation: npt.ArrayLike | None = None,
                goal_position: npt.ArrayLike | None = None, goal_orientation: npt.ArrayLike | None = None,
                time_scale: float = 1.0, goal_velocity: npt.ArrayLike | None = None,
                goal_angular_velocity: npt.ArrayLike | None = None, goal_motion_duration: float | None = None,
                duration: float | None = None, dt: float = 0.001, start_velocity: npt.ArrayLike | None = None,
                start_angular_velocity: npt.ArrayLike | None = None) -> Trajectory:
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
        t, P, U, s = self.rollout_task(start_position, start_orientation, goal_position, goal_orientation,
                                       time_scale, goal_velocity, goal_angular_velocity, goal_motion_duration,
                                       duration, dt, start_velocity, start_angular_velocity)
        Y, _ = self.roll(s, U, dt, P)
        if not np.isfinite(Y).all():
            raise InvalidInputError("the rollout diverged (non-finite values); check dt and the gains")
        return self._trajectory(t, Y, U)

    def roll(self, s: npt.ArrayLike, U: np.ndarray, dt: float, P: npt.ArrayLike,
             states: bool = False) -> tuple[np.ndarray, ...]:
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
        st = self.structure
        O, G = st.output, st.goal

        def get(k):
            return Y[O[k]].T.copy()
        return Trajectory(t=t, position=get("position"), velocity=get("velocity"),
                          acceleration=get("acceleration"),
                          orientation=get("orientation") if ori else None,
                          angular_velocity=get("angular_velocity") if ori else None,
                          angular_acceleration=get("angular_acceleration") if ori else None,
                          tau=Y[O.index("tau")].copy(), phase=Y[O.index("phase")].copy(),
                          goal_position=U[G["position"]].T.copy(),
                          goal_orientation=U[G["orientation"]].T.copy() if ori else None)

    # ------------------------------------------------------------------ forcing terms
    def phase(self, t: npt.ArrayLike, time_scale: float = 1.0) -> np.ndarray:
        """Phase ``x(t) = exp(-alpha_x t / (kappa tau_d))`` for a fixed tau."""
        return np.exp(-self.params.alpha_x * np.asarray(t, float) / (time_scale * self.tau_d))

    def basis_matrix(self, x: npt.ArrayLike) -> np.ndarray:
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

    def forcing(self, x: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray | None]:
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
             "fit_info": jsonable(self.fit_info)}
        if self.weight_covariance is not None:       # optional key: fits to several demonstrations
            from .distribution import covariance_factor
            d["weight_covariance_factor"] = covariance_factor(self.weight_covariance).tolist()
        return d

    def save(self, path: PathLike) -> None:
        """Write the model as versioned JSON, atomically."""
        atomic_write_json(path, self.to_dict())

    @classmethod
    def from_dict(cls, d: dict, source: str = "model") -> CompositeDMP:
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise ModelFileError(f"{source}: not a cdmp model file (format must be {FORMAT!r})")
        if d.get("version") != VERSION:
            raise ModelFileError(f"{source}: schema version {d.get('version')!r}, this cdmp reads "
                                 f"version {VERSION}; refit the model or upgrade cdmp")
        try:
            unknown = set(d["params"]) - set(DMPParams.names())
            if unknown:
                raise ModelFileError(f"{source}: unknown parameter(s) {sorted(unknown)}")
            params = DMPParams(**{**LEGACY_DEFAULTS, **d["params"]})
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
            F = d.get("weight_covariance_factor")
            if F is not None:
                D = 3 * N * (2 if ori else 1)
                F = np.asarray(F, dtype=float)
                F = _checked(source, "weight_covariance_factor", F, (D, F.shape[1] if F.ndim == 2 else -1))
                m.weight_covariance = F @ F.T
        except KeyError as e:
            raise ModelFileError(f"{source}: missing field {e}") from e
        except (InvalidParameterError, TypeError, ValueError) as e:
            raise ModelFileError(f"{source}: invalid content: {e}") from e
        _check_model_values(m, source)
        return m

    @classmethod
    def load(cls, path: PathLike) -> CompositeDMP:
        """Read a model written by :meth:`save`; validates format, version, shapes and values."""
        text = read_text(path, MAX_MODEL_BYTES, "model file", ModelFileError)
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise ModelFileError(f"{path}: not valid JSON (truncated?): {e}") from e
        except (RecursionError, ValueError) as e:      # deeply nested or huge integer literals
            raise ModelFileError(f"{path}: not a cdmp model file ({type(e).__name__})") from None
        return cls.from_dict(d, source=str(path))

    def __repr__(self) -> str:
        kind = "composite" if self.has_orientation else "position-only"
        return (f"CompositeDMP({kind}, N={self.params.n_basis}, tau_d={self.tau_d:g} s, "
                f"fit={self.fit_info.get('method', '?')})")


def _check_model_values(m: CompositeDMP, source: str) -> None:
    """Refuse a model whose numbers no fit produces: the basis must be a basis, masks 0/1,
    orientations unit quaternions, tau_d positive (a tampered file would otherwise plan a
    motion metres off, or divide by zero)."""
    def bad(what):
        raise ModelFileError(f"{source}: {what}; refit the model (cdmp fit) rather than editing it")
    if not (np.isfinite(m.tau_d) and m.tau_d > 0):
        bad(f"tau_d must be > 0 s, got {m.tau_d}")
    if not (m.widths > 0).all():
        bad("widths must all be > 0")
    c = m.centers
    if not ((c > 0).all() and (c <= 1.0 + 1e-12).all() and (np.diff(c) < 0).all()):
        bad("centers must be phases in (0, 1], strictly decreasing")
    masks = [("mask_position", m.mask_position)]
    if m.has_orientation:
        masks.append(("mask_orientation", m.mask_orientation))
        for name, q in (("start_orientation", m.start_orientation), ("goal_orientation", m.goal_orientation)):
            if abs(float(np.linalg.norm(q)) - 1.0) > UNIT_TOL:
                bad(f"{name} must be a unit quaternion [w, x, y, z]")
    for name, mk in masks:
        if not np.isin(mk, (0.0, 1.0)).all():
            bad(f"{name} must hold only 0 and 1 (whether an axis is spatially scaled), got {mk.tolist()}")


def _checked(source, key, value, shape):
    a = np.asarray(value, dtype=float)
    if a.shape != shape:
        raise ModelFileError(f"{source}: {key} has shape {a.shape}, expected {shape}")
    if not np.isfinite(a).all():
        raise ModelFileError(f"{source}: {key} has non-finite values")
    return a



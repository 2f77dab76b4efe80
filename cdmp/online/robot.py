"""Robot arm kinematics with Pinocchio: forward kinematics, frame Jacobian, limits, inverse kinematics.

:class:`Robot` wraps a Pinocchio model of a serial arm and one end-effector frame.
It loads the arms shipped by ``example-robot-data`` by name (``"panda"``,
``"ur5"``) or any URDF file, and exposes

- :meth:`Robot.forward_kinematics` -> position (3,) m and orientation (4,) **wxyz**,
- :meth:`Robot.jacobian` -> the (6, n) frame Jacobian in Pinocchio's
  ``LOCAL_WORLD_ALIGNED`` convention: rows ``[v; omega]``, the world-frame twist
  of the frame *at the frame's origin*, the same twist a :class:`cdmp.Trajectory`
  holds (``velocity``, ``angular_velocity``),
- joint position and velocity limits read from the URDF (overridable),
- :meth:`Robot.inverse_kinematics` (damped least squares with restarts), raising
  :class:`cdmp.UnreachableError` that says by how far a pose is out of reach.

Pinocchio stores quaternions as ``[x, y, z, w]``; cdmp everywhere else as
``[w, x, y, z]``. The conversion happens in this module only, with
:func:`cdmp.quaternion.to_xyzw` / :func:`cdmp.quaternion.from_xyzw`.
"""

from __future__ import annotations

import glob
import os
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .. import quaternion as Q
from ..choices import ROBOT_PLACEMENTS, TOOL_ORIENTATIONS
from ..demonstration import Demonstration
from ..errors import InvalidParameterError, ModelFileError, UnreachableError
from ..validate import choice, number, unit_quaternion, vector

__all__ = ["Robot", "ROBOTS", "example_robot_data_dir", "place_demonstration", "pinocchio"]

#: Arms known by name: URDF path inside example-robot-data's ``robots`` folder, default
#: end-effector frame, joints to lock (fingers) and the home configuration of the arm joints.
ROBOTS = {
    "panda": dict(urdf="panda_description/urdf/panda.urdf", frame="panda_hand_tcp",
                  locked={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0},
                  # the "default" group state of example-robot-data's panda.srdf
                  home=[0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398]),
    "ur5": dict(urdf="ur_description/urdf/ur5_robot.urdf", frame="tool0", locked={},
                # the usual UR "home": elbow up, tool pointing down (q = 0 is a stretched singularity)
                home=[0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0]),
}

#: Inverse kinematics tolerances (m, rad) and the default number of random restarts.
IK_TOL_POSITION = 1e-6
IK_TOL_ORIENTATION = 1e-6
IK_RESTARTS = 12


def pinocchio() -> ModuleType:
    """The ``pinocchio`` module (imported on first use, so that ``import cdmp`` does not load it).

    Raises
    ------
    ModelFileError : Pinocchio is not installed (the message says how to install it)
    """
    try:
        import pinocchio
    except ImportError as e:  # pragma: no cover - pinocchio is a dependency of cdmp.online.robot
        raise ModelFileError("cdmp.online.robot needs Pinocchio: pip install pin example-robot-data") from e
    return pinocchio


def example_robot_data_dir() -> str:
    """The ``robots`` folder of the installed ``example-robot-data`` package.

    Looks in ``EXAMPLE_ROBOT_DATA_MODEL_DIR`` first, then in the Python package
    ``example_robot_data`` (if its loaders are installed), then in the cmeel prefix
    that the ``example-robot-data`` wheel installs into.
    """
    env = os.environ.get("EXAMPLE_ROBOT_DATA_MODEL_DIR")
    cands = [env] if env else []
    try:
        import example_robot_data as erd  # the optional loaders package
        cands.append(erd.getModelPath("panda_description/urdf/panda.urdf"))
    except Exception:  # noqa: BLE001 - absent or another layout: fall through
        pass
    try:
        import cmeel
        cands.append(os.path.join(str(cmeel.__path__[0]) + ".prefix", "share", "example-robot-data",
                                  "robots"))
    except Exception:  # noqa: BLE001
        pass
    import sys
    for p in sys.path:
        cands.extend(glob.glob(os.path.join(p, "cmeel.prefix", "share", "example-robot-data", "robots")))
    for c in cands:
        if c and os.path.isdir(os.path.join(c, "panda_description")):
            return c
    raise ModelFileError("example-robot-data is not installed (no robots folder found); "
                         "pip install example-robot-data, or set EXAMPLE_ROBOT_DATA_MODEL_DIR, "
                         "or load a URDF with Robot.from_urdf(path, frame)")


def _limits_array(name, v, n, default):
    """``n`` finite numbers (one per joint; a single number is used for every joint)."""
    if v is None:
        return np.array(default, dtype=float)
    if np.size(v) == 1:
        return np.full(n, number(np.ravel(v)[0], name))
    return vector(v, n, f"{name} (one per joint)", error=InvalidParameterError)


class Robot:
    """A serial arm (Pinocchio model) with one end-effector frame.

    Parameters
    ----------
    model : pinocchio.Model with ``nq == nv`` (revolute / prismatic joints only)
    frame : name of the end-effector frame
    name : label used in reports
    home : (n,) rad, a comfortable configuration (IK seed, posture); default mid-range
    velocity_limits : (n,) rad/s or a scalar; default the URDF's ``velocity``
    lower, upper : (n,) rad; default the URDF's position limits

    Use :meth:`load` or :meth:`from_urdf` rather than this constructor.
    """

    def __init__(self, model: Any, frame: str, name: str | None = None, home: ArrayLike | None = None,
                 velocity_limits: ArrayLike | None = None, lower: ArrayLike | None = None,
                 upper: ArrayLike | None = None) -> None:
        pin = pinocchio()
        if model.nq != model.nv:
            raise InvalidParameterError(
                f"{model.name}: nq = {model.nq} != nv = {model.nv}; cdmp.online.robot supports revolute and "
                "prismatic joints only (lock continuous / free joints with from_urdf(locked_joints=))")
        if not model.existFrame(frame):
            names = [f.name for f in model.frames if f.name != "universe"]
            raise InvalidParameterError(f"{model.name} has no frame {frame!r}; frames: {names}")
        self.model = model
        self.data = model.createData()
        self.frame = frame
        self.frame_id = model.getFrameId(frame)
        self.name = name or model.name
        self.n = int(model.nv)
        self.joint_names = [model.names[i] for i in range(1, model.njoints)]
        self.lower = _limits_array("lower", lower, self.n, model.lowerPositionLimit)
        self.upper = _limits_array("upper", upper, self.n, model.upperPositionLimit)
        if (self.upper < self.lower).any():
            raise InvalidParameterError(f"joint limits need lower <= upper, got {self.lower} / {self.upper}")
        self.velocity_limits = _limits_array("velocity_limits", velocity_limits, self.n, model.velocityLimit)
        if (self.velocity_limits <= 0).any():
            raise InvalidParameterError(
                f"velocity_limits must be > 0 rad/s; got {self.velocity_limits} (a URDF without "
                "<limit velocity=...> gives 0: pass velocity_limits=)")
        mid = np.where(np.isfinite(self.lower + self.upper), 0.5 * (self.lower + self.upper), 0.0)
        self.home = _limits_array("home", home, self.n, mid)
        self._ref = pin.LOCAL_WORLD_ALIGNED

    # ------------------------------------------------------------------ construction
    @classmethod
    def load(cls, name: str, frame: str | None = None, **kw) -> Robot:
        """An arm of ``example-robot-data`` by name: ``"panda"`` (7 joints, fingers locked,
        frame ``panda_hand_tcp``) or ``"ur5"`` (6 joints, frame ``tool0``).

        Keyword arguments (``velocity_limits``, ``lower``, ``upper``, ``home``) override the
        model's values.
        """
        key = str(name).lower()
        if key not in ROBOTS:
            raise InvalidParameterError(f"unknown robot {name!r}; known: {sorted(ROBOTS)} "
                                        "(or use Robot.from_urdf(path, frame))")
        spec = ROBOTS[key]
        path = os.path.join(example_robot_data_dir(), spec["urdf"])
        kw.setdefault("home", spec["home"])
        return cls.from_urdf(path, frame or spec["frame"], locked_joints=spec["locked"], name=key, **kw)

    @classmethod
    def from_urdf(cls, path: str | os.PathLike, frame: str | None = None, locked_joints: dict | None = None,
                  name: str | None = None, **kw) -> Robot:
        """An arm from a URDF file (kinematics only; meshes are not read).

        Parameters
        ----------
        path : URDF file
        frame : end-effector frame; default the last frame of the model
        locked_joints : ``{joint name: value}`` joints to freeze (grippers, mimic joints)
        name : label for reports (default the URDF's robot name)
        kw : ``home``, ``velocity_limits``, ``lower``, ``upper`` overrides
        """
        pin = pinocchio()
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise ModelFileError(f"{path}: no such URDF file")
        try:
            model = pin.buildModelFromUrdf(path)
        except (RuntimeError, ValueError) as e:
            raise ModelFileError(f"{path}: Pinocchio cannot read this URDF: {e}") from e
        if locked_joints:
            ids, q_ref = [], pin.neutral(model)
            for jn, val in locked_joints.items():
                if not model.existJointName(jn):
                    raise InvalidParameterError(f"{path}: locked joint {jn!r} does not exist")
                jid = model.getJointId(jn)
                ids.append(jid)
                q_ref[model.idx_qs[jid]] = float(val)
            model = pin.buildReducedModel(model, ids, q_ref)
        if frame is None:
            frame = model.frames[len(model.frames) - 1].name
        return cls(model, frame, name=name, **kw)

    def with_limits(self, velocity_limits: ArrayLike | None = None, lower: ArrayLike | None = None,
                    upper: ArrayLike | None = None) -> Robot:
        """A copy of this robot with some limits replaced (others kept)."""
        return Robot(self.model, self.frame, self.name, self.home,
                     self.velocity_limits if velocity_limits is None else velocity_limits,
                     self.lower if lower is None else lower, self.upper if upper is None else upper)

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, {self.n} joints, frame {self.frame!r})"

    # ------------------------------------------------------------------ kinematics
    def check_configuration(self, q: ArrayLike) -> np.ndarray:
        """``q`` as ``n`` finite joint values (a float array), or :class:`cdmp.InvalidInputError`."""
        return vector(q, self.n, "q (joint values)")

    def placement(self, q: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``(p (3,), R (3, 3))`` of the end-effector frame in the base frame."""
        pin = pinocchio()
        pin.framesForwardKinematics(self.model, self.data, self.check_configuration(q))
        M = self.data.oMf[self.frame_id]
        return M.translation.copy(), M.rotation.copy()

    def forward_kinematics(self, q: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Position (3,) m and orientation (4,) wxyz of the end-effector frame at ``q`` (n,) rad."""
        pin = pinocchio()
        p, R = self.placement(q)
        return p, Q.from_xyzw(pin.Quaternion(R).coeffs())

    def jacobian(self, q: ArrayLike) -> np.ndarray:
        """Frame Jacobian (6, n), ``LOCAL_WORLD_ALIGNED``: ``[v; omega] = J q'`` with ``v`` the
        world-frame velocity of the frame origin (m/s) and ``omega`` the world-frame angular
        velocity (rad/s)."""
        pin = pinocchio()
        q = self.check_configuration(q)
        return pin.computeFrameJacobian(self.model, self.data, q, self.frame_id, self._ref).copy()

    def column_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(linear (n,), angular (n,))``: bounds on ``|J_v[:, i]|`` (m/rad, or 1 for a prismatic
        joint) and ``|J_w[:, i]|`` (1 for a revolute joint, 0 for a prismatic one) that hold at every
        configuration: a revolute column is ``[z_i x (p - o_i); z_i]``, and ``|p - o_i|`` is at
        most the sum of the lengths of the joint placements after joint ``i`` on the frame's chain
        plus the frame's offset (triangle inequality). A joint off the chain has a zero column;
        one of another type gets ``inf`` (no bound known)."""
        m = self.model
        chain, j = [], m.frames[self.frame_id].parentJoint
        while j > 0:
            chain.append(j)
            j = m.parents[j]
        chain.reverse()
        norm = lambda t: float(np.sqrt(np.dot(t, t)))  # noqa: E731
        lin, ang = np.zeros(self.n), np.zeros(self.n)
        after = norm(m.frames[self.frame_id].placement.translation)
        for j in reversed(chain):          # after: the reach from joint j's origin to the frame
            kind, iv = m.joints[j].shortname(), m.joints[j].idx_v
            if kind.startswith("JointModelR"):
                lin[iv], ang[iv] = after, 1.0
            elif kind.startswith("JointModelP"):
                lin[iv], ang[iv] = 1.0, 0.0
            else:
                lin[iv], ang[iv] = np.inf, np.inf
            after += norm(m.jointPlacements[j].translation)
        return lin, ang

    def kinematics(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(p (3,), R (3, 3), J (6, n))`` in one pass (the filter's hot path; no input checks).

        The returned arrays are fresh copies."""
        pin = pinocchio()
        J = pin.computeFrameJacobian(self.model, self.data, q, self.frame_id, self._ref)
        M = self.data.oMf[self.frame_id]
        return M.translation.copy(), M.rotation.copy(), J.copy()

    def forward_kinematics_path(self, qs: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """FK along a joint path ``qs`` (T, n): positions (T, 3), orientations (T, 4) wxyz
        (sign-continuous)."""
        pin = pinocchio()
        qs = np.asarray(qs, dtype=float)
        P = np.empty((qs.shape[0], 3))
        X = np.empty((qs.shape[0], 4))
        for k, q in enumerate(qs):
            pin.framesForwardKinematics(self.model, self.data, q)
            M = self.data.oMf[self.frame_id]
            P[k] = M.translation
            X[k] = pin.Quaternion(M.rotation).coeffs()
        return P, Q.make_continuous(Q.from_xyzw(X))[0]

    def within_limits(self, q: ArrayLike, tol: float = 0.0) -> bool:
        q = self.check_configuration(q)
        return bool(((q >= self.lower - tol) & (q <= self.upper + tol)).all())

    # ------------------------------------------------------------------ inverse kinematics
    def inverse_kinematics(self, position: ArrayLike, orientation: ArrayLike | None = None,
                           q0: ArrayLike | None = None, restarts: int = IK_RESTARTS,
                           max_iter: int = 300, tol_position: float = IK_TOL_POSITION,
                           tol_orientation: float = IK_TOL_ORIENTATION, damping: float = 1e-3,
                           seed: int = 0) -> np.ndarray:
        """Joint configuration (n,) that puts the frame at a pose, within the joint limits.

        Damped least squares (``dq = J^T (J J^T + damping^2 I)^-1 e``, steps clipped to the
        joint limits) from ``q0`` (default :attr:`home`), then from ``restarts`` seeded random
        configurations; the solution closest to the seed ``q0`` among the converged ones wins.

        Parameters
        ----------
        position : (3,) m
        orientation : (4,) wxyz, or None for a position-only target
        q0 : (n,) seed configuration

        Raises
        ------
        UnreachableError
            No configuration within the limits reaches the pose; ``distance`` is the smallest
            position error found (m) and the message also gives the orientation error (rad).
        """
        pin = pinocchio()
        p_t = vector(position, 3, "position")
        R_t = None
        if orientation is not None:
            qo = unit_quaternion(orientation, "orientation")
            R_t = pin.Quaternion(Q.to_xyzw(qo)).toRotationMatrix()
        seed_q = self.home.copy() if q0 is None else self.check_configuration(q0)
        lo = np.where(np.isfinite(self.lower), self.lower, -np.pi)
        hi = np.where(np.isfinite(self.upper), self.upper, np.pi)
        rlo, rhi = np.maximum(lo, -np.pi), np.minimum(hi, np.pi)
        rng = np.random.default_rng(seed)
        seeds = [np.clip(seed_q, lo, hi)] + [rlo + (rhi - rlo) * rng.random(self.n) for _ in range(restarts)]
        best = (np.inf, np.inf, None)
        found = []
        for q in seeds:
            q, ep, eo = self._damped_least_squares(q.copy(), p_t, R_t, lo, hi, max_iter, damping,
                                                   tol_position, tol_orientation)
            if ep < tol_position and eo < tol_orientation:
                found.append(q)
                if np.linalg.norm(q - seed_q) < 1.0:
                    break
            elif ep + eo < best[0] + best[1]:
                best = (ep, eo, q)
        if found:
            return min(found, key=lambda x: np.linalg.norm(x - seed_q))
        raise UnreachableError(
            f"{self.name}: pose out of reach: the closest configuration within the joint limits "
            f"({1 + restarts} IK starts) misses the position by {best[0] * 1000:.1f} mm and the "
            f"orientation by {best[1]:.3f} rad; move the target {best[0] * 1000:.1f} mm closer to "
            "the robot's workspace (or relax its joint limits)", distance=float(best[0]))


    def _damped_least_squares(self, q, p_t, R_t, lo, hi, max_iter, damping,
                              tol_position, tol_orientation):
        """IK iterations from ``q``: ``(q, position error, orientation error)`` at the end."""
        pin = pinocchio()
        rows = slice(0, 6) if R_t is not None else slice(0, 3)
        for _ in range(max_iter):
            J = pin.computeFrameJacobian(self.model, self.data, q, self.frame_id, self._ref)[rows]
            M = self.data.oMf[self.frame_id]
            e_p = p_t - M.translation
            e_o = pin.log3(R_t @ M.rotation.T) if R_t is not None else np.zeros(3)
            ep, eo = np.linalg.norm(e_p), np.linalg.norm(e_o)
            if ep < tol_position and eo < tol_orientation:
                break
            e = np.concatenate([e_p, e_o])[rows]
            dq = J.T @ np.linalg.solve(J @ J.T + damping ** 2 * np.eye(J.shape[0]), e)
            nd = np.linalg.norm(dq)
            if nd > 0.5:
                dq *= 0.5 / nd
            q = np.clip(q + dq, lo, hi)
        return q, ep, eo


def place_demonstration(demo: Demonstration, robot: Robot, anchor: str = "start", orientation: str = "keep",
                        offset: ArrayLike | None = None) -> Demonstration:
    """A copy of a demonstration moved into a robot's workspace.

    The positions are translated so that the ``anchor`` lands on the position of the robot's
    home pose (``FK(robot.home)``) plus ``offset``; the orientations are kept
    (``orientation="keep"``), or all right-multiplied by one constant rotation so that the first
    one equals the home orientation (``"home"``: the same motion with the tool mounted
    differently on the flange). Both changes leave the world-frame velocities and angular
    velocities unchanged, so a DMP fitted to the copy is the same skill.

    Parameters
    ----------
    demo : cdmp.Demonstration
    robot : Robot
    anchor : ``"start"`` (first sample) or ``"middle"`` (midpoint of first and last sample)
    orientation : ``"keep"`` or ``"home"`` (ignored without orientation)
    offset : (3,) m added to the target of the anchor (default 0)

    Returns
    -------
    cdmp.Demonstration (same times)
    """
    choice(anchor, tuple(a for a in ROBOT_PLACEMENTS if a != "none"), "anchor")
    choice(orientation, TOOL_ORIENTATIONS, "orientation")
    p_home, q_home = robot.forward_kinematics(robot.home)
    if offset is not None:
        p_home = p_home + vector(offset, 3, "offset", error=InvalidParameterError)
    P = np.asarray(demo.position)
    a = P[0] if anchor == "start" else 0.5 * (P[0] + P[-1])
    O = demo.orientation
    if O is not None and orientation == "home":
        O = Q.multiply(O, Q.multiply(Q.conjugate(O[0]), q_home)[None, :])
    return Demonstration(demo.t, P + (p_home - a), O, window=demo.window)

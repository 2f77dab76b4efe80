"""``cdmp.fit([demo, demo, ...])``: one skill from several demonstrations.

Steps (see ``docs/multi.md`` for the measurements behind the choices):

1. **Checks.** A list of :class:`~cdmp.Demonstration`; all with orientation or all without
   (:class:`~cdmp.errors.IncompatibleDemonstrationsError` otherwise). Quaternion hemispheres are
   made consistent: a demonstration whose start quaternion lies in the other hemisphere than
   the first demonstration's is negated as a whole (``q`` and ``-q`` are the same rotation; the
   sign continuity inside each demonstration is kept). A one-element list is a single fit.
2. **Alignment** to a common phase (:mod:`cdmp.fitting.align`, ``align="dtw"`` by default):
   the demonstrations are resampled on one timeline of the mean duration, each feature at the
   demonstrations' average time. A demonstration whose aligned path stays farther than
   ``max_misalignment`` (relative to the motion's extent) from the mean is not the same skill:
   refused with :class:`~cdmp.errors.IncompatibleDemonstrationsError`.
3. **One weight vector per demonstration** in the shared basis: each aligned demonstration is
   fitted by :func:`cdmp.fit` with the caller's settings (``n_basis``, ``method`` ``lstsq`` or
   ``gd``, ``objective``, every DMP parameter), giving its forcing term ``F_i = S_d,i W_i,own``
   (unscaled). With ``S_i`` the *shared* model's spatial scaling at demonstration ``i``'s start
   and goal, the model's weights are the least-squares estimate ``W = argmin sum_i |S_i W - F_i|²``
   (per position / orientation block): the mean of the per-demonstration weights
   ``S_i⁻¹ F_i``, each weighted by ``S_iᵀ S_i``. For the diagonal scaling that is, per axis,
   ``sum d_i F_i / sum d_i²`` (``d_i`` the demonstrated displacement): a demonstration whose
   displacement on an axis is nearly zero says little about how that axis scales and counts
   little, instead of dividing by ~0 (the plain mean of ``F_i / d_i``: 1.6 rad orientation RMSE
   on openbox, docs/multi.md). Demonstration ``i``'s own weight vector is
   ``W_i = W + D_i - mean_j D_j``, ``D_i = S_d⁻¹ (F_i - S_i W)``: the mean plus what the mean
   misses at demonstration ``i``'s task, expressed at the nominal task (``S_d``), centred so that
   ``mean_i W_i = W``.
4. **The model.** Its nominal task is the demonstrations' mean: mean start and goal positions,
   mean start and goal orientations (:func:`cdmp.quaternion.mean`), mean duration. Its weights
   are ``W = mean_i W_i`` (used by default); ``weight_covariance`` is ``sum_i (W_i - W)(W_i - W)ᵀ / (n - 1)``
   (rank at most ``n - 1``), in the order ``[weights_position.ravel(),
   weights_orientation.ravel()]``. :meth:`CompositeDMP.sample` draws models from ``N(W, covariance)``.
5. ``method="nlp"``: steps 1-4 with ``lstsq``, then the constrained fit of the mean model
   against the mean aligned demonstration (limits at ``time_scale`` and over ``envelope``, see
   :mod:`cdmp.fitting.constrained`). The covariance is that of the unconstrained weights:
   samples of such a model are not certified.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from .. import quaternion as Q
from ..choices import ALIGNMENTS
from ..demonstration import Demonstration
from ..errors import IncompatibleDemonstrationsError, InvalidParameterError
from ..validate import choice, number
from .align import align_demonstrations
from .fit import _empty_model, fit
from .targets import reproduction_rmse, rmse, scaling_mask

__all__ = ["fit_many", "check_demonstrations", "consistent_hemispheres", "mean_demonstration",
           "ALIGNMENTS", "MAX_MISALIGNMENT", "MULTI_KEYS"]

#: Largest alignment residual (RMS distance of a demonstration's DTW-aligned feature path to the
#: mean path, relative to the motion's extent) of demonstrations of one skill. Measured on
#: RoboTasks9 (docs/multi.md): at most 0.157 within a task (scoop); mixes of two tasks reach
#: 0.17-0.5 (the closest, bottle2shelf with matfolding, 0.168, passes this threshold).
MAX_MISALIGNMENT = 0.2
#: Keyword arguments of :func:`cdmp.fit` that only the multi-demonstration fit takes.
MULTI_KEYS = ("align", "max_misalignment")


def consistent_hemispheres(demos: Sequence[Demonstration]) -> list[Demonstration]:
    """``demos`` with each orientation negated where its start lies in the other hemisphere
    than the first demonstration's start (same rotations; averaging needs one hemisphere)."""
    ref = demos[0].orientation[0] if demos[0].has_orientation else None
    out = []
    for d in demos:
        if ref is not None and float(d.orientation[0] @ ref) < 0:
            d = Demonstration(d.t, d.position, -d.orientation, window=d.window)
        out.append(d)
    return out


def check_demonstrations(demos: Any) -> list[Demonstration]:
    """The validated list of demonstrations of a multi-demonstration fit (see step 1)."""
    if isinstance(demos, Demonstration) or not isinstance(demos, (list, tuple)):
        raise InvalidParameterError(
            f"demos must be a list of cdmp.Demonstration, got {type(demos).__name__}")
    if not demos:
        raise InvalidParameterError("demos is an empty list; give at least one cdmp.Demonstration")
    bad = [i for i, d in enumerate(demos) if not isinstance(d, Demonstration)]
    if bad:
        raise InvalidParameterError(f"demos[{bad[0]}] is a {type(demos[bad[0]]).__name__}, not a "
                                    "cdmp.Demonstration; build one with cdmp.Demonstration(t, position, "
                                    "orientation)")
    ori = [d.has_orientation for d in demos]
    if any(ori) and not all(ori):
        without = [i for i, o in enumerate(ori) if not o]
        raise IncompatibleDemonstrationsError(
            f"demonstration(s) {without} have no orientation but the others do; one model needs "
            "all with orientation or all without (drop them, or fit positions only by passing "
            "Demonstration(d.t, d.position) for every one)")
    return consistent_hemispheres(list(demos))


def mean_demonstration(demos: Sequence[Demonstration]) -> Demonstration:
    """The sample-wise mean of demonstrations on one time grid (positions averaged,
    orientations by :func:`cdmp.quaternion.mean`)."""
    t = demos[0].t
    p = np.mean([d.position for d in demos], axis=0)
    q = None
    if demos[0].has_orientation:
        q = Q.mean(np.array([d.orientation for d in demos]))
    return Demonstration(t, p, q, window=demos[0].window)


def _shared_model(demos, params):
    """The model laid out on the demonstrations' mean task (zero weights)."""
    m = _empty_model(demos[0], params)
    m.tau_d = float(demos[0].duration)
    p0 = np.mean([d.position[0] for d in demos], axis=0)
    g = np.mean([d.position[-1] for d in demos], axis=0)
    tol = params.zero_displacement_tol
    m.start_position, m.goal_position, m.mask_position = p0, g, scaling_mask(g - p0, tol)
    if m.has_orientation:
        q0 = Q.mean(np.array([d.orientation[0] for d in demos]))
        qg = Q.mean(np.array([d.orientation[-1] for d in demos]))
        if float(qg @ m.goal_orientation) < 0:
            qg = -qg
        m.start_orientation, m.goal_orientation = q0, qg
        m.mask_orientation = scaling_mask(Q.log_error(qg, q0), tol)
    return m


def _task_forcing(shared, own, demo):
    """Demonstration ``demo``'s forcing weights ``S_d,own W_own`` (its own fit, unscaled) and the
    shared model's run-time scaling for the demonstration's start and goal: lists over the
    blocks (position[, orientation]) of (3, N) and (3, 3) arrays."""
    ori = shared.has_orientation
    z3 = np.zeros(3)
    q0 = demo.orientation[0] if ori else None
    qg = demo.orientation[-1] if ori else None
    U = shared.goal_sequence(np.zeros(1), demo.position[-1], qg, z3, z3 if ori else None, None, 1.0)
    Sp, So = shared.compiled("scaling")(U[:, 0], shared.param_vector(demo.position[0], q0))
    Spd, Sod = own.compiled("scaling_demo")(own.param_vector())
    F = [np.asarray(Spd) @ own.weights_position]
    S = [np.asarray(Sp)]
    if ori:
        F.append(np.asarray(Sod) @ own.weights_orientation)
        S.append(np.asarray(So))
    return F, S


def _shared_weights(shared, own, demos):
    """Weights of ``shared`` (D,) and one weight vector per demonstration (n, D) (step 3).

    Per block (position, orientation), with ``F_i`` demonstration ``i``'s forcing weights and
    ``S_i`` the shared model's scaling at its task: the weights are the least-squares estimate
    ``argmin_W sum_i |S_i W - F_i|^2`` and demonstration ``i`` is ``W + D_i - mean_j D_j`` with
    ``D_i = S_d^-1 (F_i - S_i W)``, ``S_d`` the scaling at the nominal task (so the mean of the
    per-demonstration weights is ``W``).
    """
    FS = [_task_forcing(shared, m, d) for m, d in zip(own, demos)]
    Sd = shared.compiled("scaling_demo")(shared.param_vector())
    mean, rows = [], []
    for b in range(len(FS[0][0])):
        F = [fs[0][b] for fs in FS]
        S = [fs[1][b] for fs in FS]
        A = sum(Si.T @ Si for Si in S)
        m = np.linalg.lstsq(A, sum(Si.T @ Fi for Fi, Si in zip(F, S)), rcond=None)[0]
        Sbar = np.asarray(Sd[b])
        dev = np.array([np.linalg.lstsq(Sbar, Fi - Si @ m, rcond=None)[0].ravel() for Fi, Si in zip(F, S)])
        mean.append(m.ravel())
        rows.append(m.ravel() + dev - dev.mean(axis=0))
    return np.concatenate(mean), np.hstack(rows)


def _replay_rmse(model, demo, dt=0.002):
    """RMSE (m, rad or None) of ``model`` replayed with ``demo``'s start, goal and duration."""
    ori = model.has_orientation
    kw = dict(start_orientation=demo.orientation[0], goal_orientation=demo.orientation[-1]) if ori else {}
    tr = model.rollout(demo.position[0], goal_position=demo.position[-1], time_scale=demo.duration / model.tau_d,
                       duration=demo.duration, dt=dt, **kw)
    t = demo.t - demo.t[0]
    p = np.column_stack([np.interp(t, tr.t, tr.position[:, k]) for k in range(3)])
    rp = rmse(np.linalg.norm(p - demo.position, axis=1))
    if not ori:
        return rp, None
    q = Q.normalize(np.column_stack([np.interp(t, tr.t, tr.orientation[:, k]) for k in range(4)]))
    return rp, rmse(Q.angle_between(q, demo.orientation))


def fit_many(demos: Sequence[Demonstration], fit_kw: dict, align: str = "dtw",
             max_misalignment: float = MAX_MISALIGNMENT) -> Any:
    """Fit one composite DMP to several demonstrations of one skill (module docstring).

    Parameters
    ----------
    demos : list of Demonstration
    fit_kw : the keyword arguments of :func:`cdmp.fit` (``n_basis``, ``method``, ``limits``,
        ``time_scale``, ``envelope``, ``objective``, ..., DMP parameters)
    align : ``"dtw"`` (the default) or ``"none"`` (see :mod:`cdmp.fitting.align`)
    max_misalignment : largest alignment residual of one skill (:data:`MAX_MISALIGNMENT`)

    Returns
    -------
    CompositeDMP with ``weight_covariance`` and in ``fit_info``: ``n_demonstrations``,
    ``align``, ``alignment_residual`` (per demonstration), ``demo_rmse_position`` /
    ``demo_rmse_orientation`` (each demonstration's own fit, reproduced on the common timeline)
    ``model_rmse_position`` / ``model_rmse_orientation`` (the model, replayed with each aligned
    demonstration's start, goal and duration, against it) and ``demo_weights`` (n, D), each
    demonstration's weight vector in the shared basis.
    """
    t0 = time.perf_counter()
    demos = check_demonstrations(demos)
    fit_kw = dict(fit_kw)
    if len(demos) == 1:
        return fit(demos[0], **fit_kw)
    align = choice(align, ALIGNMENTS, "align")
    max_misalignment = number(max_misalignment, "max_misalignment", positive=True)
    al = align_demonstrations(demos, align)
    worst = int(np.argmax(al.residual))
    if al.residual[worst] > max_misalignment:
        raise IncompatibleDemonstrationsError(
            f"demonstration {worst} differs from the others by {al.residual[worst]:.2f} of the "
            f"motion's extent after alignment (one skill: <= {max_misalignment:g}; residuals "
            f"{np.round(al.residual, 3).tolist()}); these look like different skills: fit them "
            "as separate models (or drop the outlier, or raise max_misalignment)",
            residual=al.residual.tolist())
    method = fit_kw.get("method", "lstsq")
    nlp = method == "nlp"
    limits, envelope = fit_kw.pop("limits", None), fit_kw.pop("envelope", None)
    time_scale, nlp_options = fit_kw.pop("time_scale", 1.0), fit_kw.pop("nlp_options", None)
    if nlp:
        fit_kw["method"] = "lstsq"
    own = [fit(d, **fit_kw) for d in al.demos]
    shared = _shared_model(al.demos, own[0].params)
    mean, W = _shared_weights(shared, own, al.demos)
    N = shared.params.n_basis
    shared.weights_position = mean[:3 * N].reshape(3, N)
    if shared.has_orientation:
        shared.weights_orientation = mean[3 * N:].reshape(3, N)
    dev = W - mean
    shared.weight_covariance = dev.T @ dev / (len(W) - 1)
    reps = [reproduction_rmse(m, d) for m, d in zip(own, al.demos)]
    gen = [_replay_rmse(shared, d) for d in al.demos]
    info = {k: v for k, v in own[0].fit_info.items() if not k.startswith(("forcing_rmse", "trajectory_rmse"))}
    info.update(method=method, n_demonstrations=len(demos), align=align,
                alignment_residual=al.residual.tolist(),
                demo_rmse_position=[r[0] for r in reps],
                demo_rmse_orientation=[r[1] for r in reps] if shared.has_orientation else None,
                demo_weights=W.tolist(), model_rmse_position=[r[0] for r in gen],
                model_rmse_orientation=[r[1] for r in gen] if shared.has_orientation else None)
    shared.fit_info = info
    if nlp:
        from .constrained import fit_constrained  # scipy.sparse, OSQP: loaded when used
        cov = shared.weight_covariance
        shared = fit_constrained(shared, mean_demonstration(al.demos), limits=limits,
                                 time_scale=time_scale, envelope=envelope, **(nlp_options or {}))
        shared.weight_covariance = cov
    shared.fit_info["seconds"] = time.perf_counter() - t0
    return shared

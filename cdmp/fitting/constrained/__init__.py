"""Constrained fitting: DMP weights whose generated velocities stay within bounds (``method="nlp"``).

Problem (DESIGN §1, "Weight fitting")::

    min_W   J_f(W) + mu J_traj(W)                      (paper eq. 29 + optional trajectory error)
    s.t.    |p'(t_k; W, s)|    <= v_max                for every grid sample t_k and scenario s
            |omega(t_k; W, s)| <= omega_max            (and the optional acceleration bounds)

with ``J_f = (|Phi W^T - F|^2 + lambda |W|^2) / |F|^2`` the ridge-regularised forcing-term error
relative to the lstsq targets ``F`` (:func:`cdmp.fitting.targets.forcing_targets`, ``Phi`` =
:meth:`~cdmp.CompositeDMP.basis_matrix`), minimised exactly by the lstsq weights when no bound
is active. ``J_traj`` is the mean squared position error (m², relative to the demonstrated
squared displacement) and log-orientation error of the nominal rollout against the time-scaled
demonstration. The scenarios are the nominal task (demonstrated start and goal at
``time_scale``) plus every vertex and sample of the :class:`~cdmp.Envelope`.

Modules, along the seams of the method
--------------------------------------
- :mod:`.structure`: :func:`affine_structure` proves from the symbolic RK4 ``step`` of
  :mod:`cdmp.model` (structural sparsity of its second derivatives) that phase and tau do not
  depend on the weights or the DMP errors and that the state update is *affine* in
  ``[e, z, W]``, position and orientation decoupled; the step Jacobians ``M_k = ds'/ds``,
  ``B_k = ds'/dW``.
- :mod:`.rollout`: :func:`affine_rollout` / :func:`affine_rollouts`, the grid rollout over
  ``horizon * tau`` seconds as the exact affine map ``s_k(W) = s_k(W0) + A_k (W - W0)``,
  ``A_{k+1} = M_k A_k + B_k`` (batched over scenarios, on the structurally sensitive rows).
- :mod:`.scenarios`: :func:`scenarios`, and which output each limit bounds (:data:`LIMIT_OUTPUTS`).
- :mod:`.objective`: the forcing and trajectory terms.
- :mod:`.qp`: the **position part is linear** in ``W_p`` (fixed or goal-driven tau alike): a
  convex QP with the Euclidean norm constraints imposed by cutting planes, OSQP, KKT polish and
  an exact least-distance solver, until no sample violates its bound by more than ``tol``
  relative (near degenerate optima, after 30 rounds, the position part falls back to IPOPT,
  recorded in ``fit_info``).
- :mod:`.orientation`: the **orientation part** is nonlinear only through the output map
  ``omega = omega(e_o, e_o', omega_g)``: an NLP in ``W_o`` (IPOPT via ``casadi.nlpsol``,
  warm-started from lstsq) on the lifted orientation states of the screened grid samples.
  Position and orientation weights are decoupled (checked symbolically), so solving the two
  parts separately is solving the joint problem. :mod:`.ipopt` wraps IPOPT.
- :mod:`.verify`: between grid samples ``|v(t)| <= max_k |v_k| + h²/8 max|v''|``; the bound
  imposed on the grid is ``v_max - margin`` with ``margin = 2 (h²/8 max|v''| + eps_rk4)``
  (:func:`grid_margins`). After solving, every scenario is rolled out at ``verify_dt``
  (:func:`dense_peaks`); a bound exceeded anywhere tightens the imposed bound by the excess and
  the problem is solved again; after ``max_refinements`` tries :class:`~cdmp.SolverError` is
  raised. Weights that violate a bound are never returned.
- :mod:`.probe`: the envelope check (:func:`probe_envelope`): the worst task of the whole
  envelope per limit, as :func:`cdmp.certify` searches (structured starts, block combinations,
  a compass search per limit); the tasks it finds over a limit join the constraints.
- :mod:`.infeasible`: when a solver reports infeasibility, the smallest achievable peak of each
  limit and :class:`~cdmp.InfeasibleLimitsError` with the time scale at which the requested
  bound becomes feasible (velocities scale exactly as ``1/time_scale``, accelerations as
  ``1/time_scale²``).
- :mod:`.problem` (validated options, the assembled problem) and :mod:`.driver`
  (:func:`fit_constrained`).

This package loads scipy.sparse, OSQP and IPOPT; :func:`cdmp.fit` imports it only for
``method="nlp"``.
"""

from ..targets import reproduction_rmse
from .driver import fit_constrained
from .orientation import OrientationNLP
from .rollout import AffineRollout, affine_rollout, affine_rollouts
from .scenarios import LIMIT_OUTPUTS, rollout_kwargs, scenarios
from .structure import affine_structure
from .verify import dense_peaks, grid_margins, with_weights

__all__ = ["fit_constrained", "affine_structure", "AffineRollout", "affine_rollout", "affine_rollouts", "scenarios",
           "dense_peaks", "LIMIT_OUTPUTS", "grid_margins", "reproduction_rmse", "with_weights",
           "rollout_kwargs", "OrientationNLP"]

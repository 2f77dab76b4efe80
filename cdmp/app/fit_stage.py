"""The fit stage: :func:`cdmp.fit` with ``[dmp]`` and ``[fit]``, and the ``fit`` section of the report."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from ..demonstration import Demonstration
from ..fitting.fit import fit
from ..limits import Limits
from ..model.primitive import CompositeDMP
from .metrics import reproduction_error
from .problem import Problem, no_progress

__all__ = ["fit_stage"]



def fit_stage(problem: Problem, demo: Demonstration,
              progress: Callable[[str], None] = no_progress) -> tuple[CompositeDMP, dict]:
    """Fit the model of ``[dmp]`` / ``[fit]`` to ``demo``.

    The ``nlp`` method gets the problem's limits, envelope and time scale (the limits hold
    there). The reproduction RMSE is :func:`cdmp.app.metrics.reproduction_error`: the model
    replayed with the demonstration's own start, goal and tau, against the demonstration. With
    several demonstrations (``demo.indices`` / ``demo.files``) the model is fitted to all of them
    and the RMSE is the RMS over the demonstrations of the model replayed with each one's start,
    goal and duration (``fit_info["model_rmse_*"]``).

    Returns
    -------
    model : CompositeDMP
    section : dict with ``method, rmse_position (m), rmse_orientation (rad or None), seconds``,
        ``n_basis``, the forcing-term RMSE and the method's own information.
    """
    opts = problem.fit_options()
    method = opts.pop("method")
    kw = dict(problem.dmp_params())
    if method == "nlp":
        # jerk bounds are the planner's alone (the fit bounds velocities and accelerations)
        lim = {k: v for k, v in problem.make_limits().to_dict().items() if not k.endswith("_jerk")}
        kw.update(limits=Limits(**lim), envelope=problem.make_envelope(),
                  time_scale=problem.task.get("time_scale", 1.0))
    progress(f"fitting: method {method}, N = {kw.get('n_basis', 10)} basis functions, "
             f"{demo.n_samples} samples")
    t0 = time.perf_counter()
    model = fit(problem.load_demonstrations() if problem.multi_demo else demo, method=method, **opts, **kw)
    seconds = time.perf_counter() - t0
    rp, ro = reproduction_error(model, demo)
    if problem.multi_demo:      # several demonstrations: the model replayed at each one's task
        rp = float(np.sqrt(np.mean(np.square(model.fit_info["model_rmse_position"]))))
        ro = model.fit_info["model_rmse_orientation"]
        ro = None if ro is None else float(np.sqrt(np.mean(np.square(ro))))
    info = {k: v for k, v in model.fit_info.items() if k not in ("method", "seconds")}
    section = {"method": method, "rmse_position": rp, "rmse_orientation": ro, "seconds": seconds,
               "n_demonstrations": model.fit_info.get("n_demonstrations", 1),
               "n_basis": model.params.n_basis, **info}
    progress(f"fitted in {seconds:.2f} s: reproduction RMSE {rp * 1e3:.3g} mm"
             + ("" if ro is None else f", {ro:.3g} rad"))
    return model, section

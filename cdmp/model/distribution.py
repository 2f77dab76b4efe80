"""The weight distribution of a model fitted to several demonstrations (``CompositeDMP.sample``).

``model.weight_covariance`` (D, D) is the covariance of the per-demonstration weight vectors
(:mod:`cdmp.fitting.multi`), over :meth:`CompositeDMP.weight_vector`. It has rank at most
``n_demonstrations - 1``, so it is handled as a factor ``F`` (D, r) with ``F F^T = C``: draws are
``mean + F z`` and model files store ``F``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..errors import InvalidParameterError
from ..validate import number

if TYPE_CHECKING:
    from .primitive import CompositeDMP

__all__ = ["covariance_factor", "sample_models"]


def covariance_factor(C: np.ndarray) -> np.ndarray:
    """``F`` (D, r) with ``F F^T = C`` for a positive semi-definite ``C`` (D, D), ``r`` its rank
    (eigenvalues below ``1e-12`` of the largest dropped; at least one column). Model files store
    the covariance so: ``r <= n_demonstrations - 1`` columns instead of ``D`` (6N = 1200 at
    N = 200), and any factor read back gives a symmetric positive semi-definite covariance."""
    lam, V = np.linalg.eigh(np.asarray(C, float))
    keep = lam > 1e-12 * max(float(lam[-1]), 0.0)
    keep[-1] = True
    return V[:, keep] * np.sqrt(np.maximum(lam[keep], 0.0))


def sample_models(model: CompositeDMP, n: int, rng: np.random.Generator | int | None = None) -> list[CompositeDMP]:
    """``n`` copies of ``model`` whose weights are drawn from ``N(weights, weight_covariance)``.

    The draw is ``w = mean + F z``, ``z ~ N(0, I_r)``, ``F`` = :func:`covariance_factor` (the
    eigenvectors of the ``r`` non-zero eigenvalues times their square roots): it stays in the span
    of the demonstrated weight deviations. Start, goal, duration and basis are the model's; the
    copies have no covariance and ``fit_info["sampled_from_covariance"] = True``.

    Parameters
    ----------
    n : number of models (>= 0)
    rng : numpy Generator, or a seed (None: fresh entropy)

    Raises
    ------
    InvalidParameterError
        The model has no covariance (it was fitted to one demonstration).
    """
    if model.weight_covariance is None:
        raise InvalidParameterError(
            "this model was fitted to one demonstration and has no weight covariance; fit it "
            "to several demonstrations of the skill, cdmp.fit([demo_1, demo_2, ...]), to sample")
    n = number(n, "n", integer=True, nonneg=True)
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    F = covariance_factor(model.weight_covariance)
    mean = model.weight_vector()
    out = []
    for z in rng.standard_normal((int(n), F.shape[1])):
        m = model.with_weights(mean + F @ z)
        m.fit_info["sampled_from_covariance"] = True
        out.append(m)
    return out

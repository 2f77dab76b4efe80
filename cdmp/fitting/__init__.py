"""The fitting layer: demonstration in, weights out.

- :mod:`~cdmp.fitting.fit`: :func:`fit`, the entry point;
- :mod:`~cdmp.fitting.targets`: forcing-term targets, ridge regression, the paper's gradient descent;
- :mod:`~cdmp.fitting.trajectory`: the exact least-squares fit of the reproduction;
- :mod:`~cdmp.fitting.multi`: one skill from several demonstrations (``fit([demo, ...])``), aligned
  to a common phase by :mod:`~cdmp.fitting.align`;
- :mod:`~cdmp.fitting.constrained`: weights whose motion respects limits (``method="nlp"``),
  loaded only when used (scipy.sparse, OSQP, IPOPT).
"""

from .fit import fit

__all__ = ["fit"]

"""The model layer: the one symbolic CasADi model of the composite DMP and what is derived from it.

- :mod:`~cdmp.model.layout`: the named layouts of state, goal, outputs, pose, twist, parameters;
- :mod:`~cdmp.model.symbolic`: the dynamics, written once (:func:`build`);
- :mod:`~cdmp.model.compiled`: generated C, cached on disk, loaded with ctypes;
- :mod:`~cdmp.model.params`, :mod:`~cdmp.model.primitive`, :mod:`~cdmp.model.trajectory`: the
  fitted primitive, its parameters, rollouts and files.
"""

from .layout import Layout, ParamLayout, Structure
from .params import DMPParams
from .primitive import CompositeDMP
from .symbolic import SymbolicModel, build
from .trajectory import Trajectory

__all__ = ["Layout", "ParamLayout", "Structure", "SymbolicModel", "build", "DMPParams", "CompositeDMP",
           "Trajectory"]

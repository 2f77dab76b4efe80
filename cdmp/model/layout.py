"""Named layouts of every flat vector of the model: state, goal, outputs, parameters, pose, twist.

Only this module knows where an entry sits in a vector. Every other module indexes
through a :class:`Layout` (``st.state["e_p"]`` is a ``slice``, ``st.state.index("tau")``
an ``int``), so adding an entry changes one line here and nothing else.

- state ``s = [x, tau, n_ref, e_p(3), z_p(3), e_o(3), z_o(3)]`` (15; position-only: 9; ``n_ref``
  is the tau law's reference ``|W e_ref|``, constant along a run), with the goal filter also
  ``[g_f(3), gd_f(3), gdd_f(3), qg_f(4), wg_f(3), wgd_f(3)]`` (34; position-only: 18),
- goal input ``u = [g(3), g_dot(3), q_g(4), omega_g(3)]`` (13; position-only: 6),
- outputs ``y = [position(3), velocity(3), acceleration(3), orientation(4),
  angular_velocity(3), angular_acceleration(3), tau, phase]`` (21; position-only: 11),
- pose ``[position(3), orientation(4)]``, twist ``[linear(3), angular(3)]``,
- parameters ``P``: :class:`ParamLayout`.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np

from ..choices import BASES, SPATIAL_SCALINGS
from ..errors import InvalidParameterError

if TYPE_CHECKING:
    import casadi as ca

__all__ = ["Layout", "Structure", "ParamLayout", "SCALARS", "GOAL_FILTER_STATE"]

#: State entries of the goal filter (DMPParams.goal_filter > 0): the filtered goal position, its
#: velocity and acceleration; the filtered goal orientation, its angular velocity and acceleration.
GOAL_FILTER_STATE = (("g_f", 3), ("gd_f", 3), ("gdd_f", 3), ("qg_f", 4), ("wg_f", 3), ("wgd_f", 3))
GOAL_FILTER_POSITION = ("g_f", "gd_f", "gdd_f")

#: Scalar gains in the parameter vector, in order.
SCALARS = ("alpha_z", "beta_z", "alpha_x", "gamma", "rho", "tau_d", "kappa", "tau_min_ratio", "tau_max_ratio",
           "adapt", "x_end", "goal_filter", "ref_initial")


class Layout:
    """Named consecutive slices of one flat vector.

    Parameters
    ----------
    items : sequence of ``(name, length)`` in vector order
    """

    __slots__ = ("slices", "size", "_names")

    def __init__(self, items: Iterable[tuple[str, int]]):
        self.slices: dict[str, slice] = {}
        k = 0
        for name, n in items:
            self.slices[name] = slice(k, k + n)
            k += n
        self.size: int = k
        self._names = tuple(self.slices)

    def __getitem__(self, name: str) -> slice:
        return self.slices[name]

    def __contains__(self, name: str) -> bool:
        return name in self.slices

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return self.size

    def __repr__(self) -> str:
        body = ", ".join(f"{n}[{s.start}:{s.stop}]" for n, s in self.slices.items())
        return f"Layout({body})"

    def index(self, name: str) -> int:
        """Position of a scalar entry."""
        s = self.slices[name]
        if s.stop - s.start != 1:
            raise InvalidParameterError(f"{name!r} is not a scalar entry (length {s.stop - s.start})")
        return s.start

    def span(self, name: str) -> tuple[int, int]:
        """``(start, stop)`` of an entry."""
        s = self.slices[name]
        return s.start, s.stop

    def length(self, name: str) -> int:
        s = self.slices[name]
        return s.stop - s.start

    def split(self, v: np.ndarray | ca.SX | ca.MX) -> dict[str, Any]:
        """Named views (NumPy) or sub-expressions (CasADi) of ``v``; scalars as single entries."""
        return {n: (v[s.start] if s.stop - s.start == 1 else v[s]) for n, s in self.slices.items()}

    def pack(self, **values: Any) -> np.ndarray:
        """Flat vector from named values (every entry required)."""
        out = np.zeros(self.size)
        for name, s in self.slices.items():
            if name not in values:
                raise InvalidParameterError(f"entry {name!r} missing")
            v = np.asarray(values[name], dtype=float).ravel()
            if v.size != s.stop - s.start:
                raise InvalidParameterError(f"entry {name!r} needs {s.stop - s.start} values, got {v.size}")
            out[s] = v
        return out


class ParamLayout(Layout):
    """Named slices of the flat parameter vector ``P``.

    Entries: ``centers``, ``widths`` (N each), ``w_p`` (3N, axis-major), ``w_o`` (3N),
    the scalars of :data:`SCALARS`, ``p0`` (3, run-time start position), ``dp_d`` (3,
    demonstrated ``g_d - p_0d``), ``mask_p`` (3, 1 where that axis is spatially scaled),
    ``q0`` (4, run-time start orientation), ``do_d`` (3, demonstrated
    ``2 log(q_gd * conj(q_0d))``), ``mask_o`` (3).
    """

    __slots__ = ()

    def __init__(self, st: Structure):
        N = st.n_basis
        items = [("centers", N), ("widths", N), ("w_p", 3 * N)]
        if st.orientation:
            items.append(("w_o", 3 * N))
        items += [(s, 1) for s in SCALARS]
        items += [("p0", 3), ("dp_d", 3), ("mask_p", 3)]
        if st.orientation:
            items += [("q0", 4), ("do_d", 3), ("mask_o", 3)]
        super().__init__(items)


@dataclass(frozen=True)
class Structure:
    """What the compiled code depends on (everything else is a parameter), and its layouts."""

    n_basis: int
    orientation: bool
    spatial_scaling: str = "diagonal"
    basis: str = "normalized"
    goal_filter: bool = False      # the state carries the filtered goal (DMPParams.goal_filter > 0)

    def __post_init__(self):
        if self.spatial_scaling not in SPATIAL_SCALINGS:
            raise InvalidParameterError(f"spatial_scaling must be one of {SPATIAL_SCALINGS}, "
                                        f"got {self.spatial_scaling!r}")
        if self.basis not in BASES:
            raise InvalidParameterError(f"basis must be one of {BASES}, got {self.basis!r}")

    # ---- layouts (cached per instance; the dataclass is frozen, so they never change)
    @cached_property
    def state(self) -> Layout:
        items = [("x", 1), ("tau", 1), ("n_ref", 1), ("e_p", 3), ("z_p", 3)]
        if self.orientation:
            items += [("e_o", 3), ("z_o", 3)]
        if self.goal_filter:
            items += [(k, n) for k, n in GOAL_FILTER_STATE if self.orientation or k in GOAL_FILTER_POSITION]
        return Layout(items)

    @cached_property
    def goal(self) -> Layout:
        items = [("position", 3), ("velocity", 3)]
        if self.orientation:
            items += [("orientation", 4), ("angular_velocity", 3)]
        return Layout(items)

    @cached_property
    def output(self) -> Layout:
        items = [("position", 3), ("velocity", 3), ("acceleration", 3)]
        if self.orientation:
            items += [("orientation", 4), ("angular_velocity", 3), ("angular_acceleration", 3)]
        return Layout(items + [("tau", 1), ("phase", 1)])

    @cached_property
    def pose(self) -> Layout:
        return Layout([("position", 3)] + ([("orientation", 4)] if self.orientation else []))

    @cached_property
    def twist(self) -> Layout:
        return Layout([("linear", 3)] + ([("angular", 3)] if self.orientation else []))

    @cached_property
    def params(self) -> ParamLayout:
        return ParamLayout(self)

    @property
    def n_state(self) -> int:
        return self.state.size

    @property
    def n_goal(self) -> int:
        return self.goal.size

    @property
    def n_out(self) -> int:
        return self.output.size

    def key(self) -> str:
        s = f"{self.n_basis}-{int(self.orientation)}-{self.spatial_scaling}-{self.basis}"
        if self.goal_filter:
            s += "-gf"
        return hashlib.sha256(s.encode()).hexdigest()[:12]


"""The planner's guard for the goal filter inside the model (issue #16).

The first step's stated goal velocity cannot be checked (there is no earlier goal to check it
against), so the model's goal filter starts from it. When the second step shows it was wrong
(the goal did not move as stated), the filter is restarted on the goal as it is now, at rest,
and the DMP is re-synced to the executed pose and twist: a wrong first statement (e.g. 10 m/s
toward the start, the goal still) cannot fling the filtered goal away.
"""

from __future__ import annotations

import numpy as np

__all__ = ["restart_goal_filter"]


def restart_goal_filter(planner) -> None:
    """Set the goal filter's states of the planner's DMP state (and of the state after the step) to
    the current goal input at rest, and mark the state for a re-sync."""
    st = planner.structure
    S, G = st.state, st.goal
    u = planner._u
    for s in (planner._s, planner._s_next):
        s[S["g_f"]] = u[G["position"]]
        s[S["gd_f"]] = s[S["gdd_f"]] = 0.0
        if st.orientation:
            q = u[G["orientation"]]
            s[S["qg_f"]] = q / np.linalg.norm(q)
            s[S["wg_f"]] = s[S["wgd_f"]] = 0.0
    planner._dirty = True

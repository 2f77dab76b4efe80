"""What a demonstration and the limits look like in SI units, and warnings where they look wrong.

cdmp works in metres, seconds and radians. A recording in millimetres, or a limit meant in
mm/s, passes every validator (the numbers are finite and positive) and then solves "fine":
the DMP is fitted to a 300 m motion and a 250 m/s limit never binds. :func:`demo_summary`
states what was read; :func:`unit_warnings` flags what is implausible for a robot arm's end
effector (thresholds: :data:`PLAUSIBLE`), each message saying the fix. ``cdmp check`` prints
both (``--strict``: a warning is a failure), ``cdmp solve`` warns.
"""

from __future__ import annotations

import numpy as np

from .. import quaternion as Q
from ..demonstration import Demonstration
from ..limits import LIMIT_UNITS, Limits

__all__ = ["PLAUSIBLE", "demo_summary", "unit_warnings", "summary_lines"]

#: Largest plausible values in SI units: a few metres of workspace and 2.5x a Franka Panda's
#: Cartesian limits (2 m/s, 13 m/s², 6500 m/s³; 2.5 rad/s, 25 rad/s², 12 500 rad/s³).
PLAUSIBLE = {"extent": 3.0, "speed": 5.0, "angular_speed": 6.25,
             "linear_velocity": 5.0, "linear_acceleration": 32.5, "linear_jerk": 16250.0,
             "angular_velocity": 6.25, "angular_acceleration": 62.5, "angular_jerk": 31250.0}
#: A velocity limit this many times the demonstration's peak (and above 1 m/s or 1 rad/s) was
#: probably meant in other units.
LIMIT_OVER_DEMO = 50.0


def demo_summary(demo: Demonstration) -> dict:
    """Duration (s), samples, position extents (3,) m, peak speed m/s and, with orientation,
    peak angular speed rad/s, total rotation (rad, summed over the samples) and the rotation
    from the first to the last orientation (rad)."""
    t, p = demo.t, demo.position
    dt = np.diff(t)
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt
    out = {"duration": demo.duration, "n_samples": demo.n_samples,
           "extent": (p.max(axis=0) - p.min(axis=0)).tolist(), "peak_speed": float(speed.max()),
           "has_orientation": demo.has_orientation, "quaternion_convention": None}
    if demo.has_orientation:
        q = demo.orientation
        step = Q.angle_between(q[1:], q[:-1])
        out.update(peak_angular_speed=float((step / dt).max()), total_rotation=float(step.sum()),
                   net_rotation=float(Q.angle_between(q[-1], q[0])), quaternion_convention="w, x, y, z")
    return out


def unit_warnings(demo: Demonstration, limits: Limits | None = None) -> list[str]:
    """One message per implausible number (empty: all plausible)."""
    s = demo_summary(demo)
    out = []
    ext = max(s["extent"])
    if ext > PLAUSIBLE["extent"]:
        out.append(f"the demonstration spans {ext:.4g} m, more than a robot arm's workspace "
                   f"({PLAUSIBLE['extent']:g} m): a file in millimetres or centimetres? Scale it to metres "
                   "(problem files: demo.position_scale = 0.001 for mm, 0.01 for cm)")
    elif s["peak_speed"] > PLAUSIBLE["speed"]:
        out.append(f"the demonstration's peak speed is {s['peak_speed']:.4g} m/s (more than "
                   f"{PLAUSIBLE['speed']:g} m/s): positions in mm or cm (demo.position_scale), or the time "
                   "column in ms (demo.duration)?")
    if s.get("peak_angular_speed", 0.0) > 4 * PLAUSIBLE["angular_speed"]:
        out.append(f"the demonstration turns at up to {s['peak_angular_speed']:.4g} rad/s: is the time column "
                   "in seconds, and are the quaternions in w, x, y, z order?")
    if limits is not None:
        peaks = {"linear_velocity": s["peak_speed"], "angular_velocity": s.get("peak_angular_speed")}
        for k, b in limits.items():
            u = LIMIT_UNITS[k]
            if b > PLAUSIBLE[k]:
                out.append(f"limits.{k} = {b:g} {u} is above what an arm can do ({PLAUSIBLE[k]:g} {u}, 2.5x a "
                           f"Franka Panda's): limits are in SI units ({u}); meant in milli-units? Divide by 1000")
            elif k in peaks and peaks[k] and b > LIMIT_OVER_DEMO * peaks[k] and b > 1.0:
                out.append(f"limits.{k} = {b:g} {u} is {b / peaks[k]:.0f}x the demonstration's peak "
                           f"({peaks[k]:.3g} {u}): it will never bind; meant in other units?")
    return out


def summary_lines(s: dict) -> list[str]:
    """``demo_summary`` as printed lines."""
    ext = ", ".join(f"{v:.4g}" for v in s["extent"])
    lines = [f"  demo     {s['n_samples']} samples over {s['duration']:.4g} s; extents [{ext}] m; "
             f"peak speed {s['peak_speed']:.4g} m/s"]
    if s["has_orientation"]:
        lines.append(f"  rotation peak angular speed {s['peak_angular_speed']:.4g} rad/s; total rotation "
                     f"{s['total_rotation']:.4g} rad (first to last {s['net_rotation']:.4g} rad); quaternions "
                     f"read as {s['quaternion_convention']}")
    return lines

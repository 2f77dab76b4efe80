"""What the ``cdmp`` command prints: progress, the summary (human lines or ``--json``), and the
one-line renderings of a plan and a certificate that :mod:`cdmp.app.cli` uses."""

from __future__ import annotations

import json
import os
import re
import sys
import time

from ..errors import CdmpError
from ..io import jsonable

__all__ = ["_Usage", "_Failed", "default_output", "shown",
           "Output", "safe_name", "fmt", "plan_lines", "obstacle_line", "verdicts", "cert_lines"]


class _Usage(CdmpError):
    """A usage error found after parsing (exit 2)."""


class _Failed(CdmpError):
    """A --strict check failed (exit 1)."""


def default_output(name: str, *parts: str) -> str:
    """Where a command writes when ``--out`` is not given: ``$CDMP_OUTPUT/<name>/...``, by default
    ``~/cdmp-output/<name>/...`` -- never the current folder unless asked (``--out .``)."""
    base = os.environ.get("CDMP_OUTPUT") or os.path.join(os.path.expanduser("~"), "cdmp-output")
    return os.path.join(base, safe_name(name), *parts)


def shown(path: str) -> str:
    """``path`` as printed: an absolute path under the home folder with ``~`` for it; others as given."""
    home = os.path.expanduser("~")
    if os.path.isabs(path) and home not in ("", os.sep) and path.startswith(home + os.sep):
        return "~" + path[len(home):]
    return path


class Output:
    """Progress on stderr (unless ``--quiet``) and the result on stdout."""

    def __init__(self, args):
        self.quiet = getattr(args, "quiet", False)
        self.json = getattr(args, "json", False)
        self.t0 = time.perf_counter()

    def progress(self, msg):
        if not self.quiet:
            print(f"[{time.perf_counter() - self.t0:6.2f} s] {msg}", file=sys.stderr, flush=True)

    def result(self, summary: dict, lines):
        """The machine-readable summary (--json) or the human lines (unless --quiet)."""
        if self.json:
            print(json.dumps(jsonable(summary), indent=2, allow_nan=False))
        elif not self.quiet:
            for line in lines:
                print(line)


def safe_name(name: str) -> str:
    """A problem name usable as one file or folder name (no separators, no '..')."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "problem"


def fmt(v, unit="", scale=1.0, digits=3):
    if v is None:
        return "-"
    return f"{v * scale:.{digits}g}{(' ' + unit) if unit else ''}"


def obstacle_line(plan):
    """The plan's ``[[obstacles]]`` line (None without obstacles)."""
    if not plan.get("obstacles"):
        return None
    how = "kept out by the filter" if plan.get("obstacles_enforced") else "NOT enforced (measured only)"
    blocked = plan.get("blocked_steps")
    return (f"           {plan['obstacles']} obstacle(s), {how}: min clearance "
            f"{fmt(plan['min_obstacle_distance'], 'mm', 1e3)}, {plan['obstacle_violations']} pose(s) inside"
            + ("" if blocked is None else f", {blocked} blocked step(s)"))


def plan_lines(plan):
    eo = plan.get("final_orientation_error")
    ws = plan.get("max_angular_speed")
    obst = obstacle_line(plan)
    return [
        f"  plan     {plan['method']}: final error {fmt(plan['final_position_error'], 'mm', 1e3)}"
        + ("" if eo is None else f" / {fmt(eo, 'rad')}")
        + (" (goal reached)" if plan.get("goal_reached") else " (goal NOT reached)"),
        f"           max |v| {fmt(plan['max_linear_speed'], 'm/s')}"
        + ("" if ws is None else f", max |w| {fmt(ws, 'rad/s')}")
        + f", {plan['limit_violations']} limit violation(s)",
    ] + ([] if obst is None else [obst])


def verdicts(cert):
    """``name: verdict (margin m)`` per limit, from a certificate section."""
    method = cert.get("method")
    verdict = cert.get("verdict") or {}
    margin = cert.get("margin") or {}
    if not isinstance(method, dict):           # a single method for every limit
        return f"{method}: " + (", ".join(f"{k} margin {fmt(v)}" for k, v in margin.items()) or "no limits set")
    parts = []
    for k, m in method.items():
        v = verdict.get(k, "")
        if m == "filter":
            extra = ""
        elif k == "obstacles":        # no margin: how deep the sampled DMP went into a shape
            extra = f", depth {fmt((cert.get('peak') or {}).get('obstacle_penetration'), 'mm', 1e3)}"
        else:
            extra = f", margin {fmt(margin.get(k))}"
        parts.append(f"{k} {v} ({m}{extra})")
    return "; ".join(parts) or "no limits set"


def cert_lines(cert):
    lines = [f"  certify  {'holds' if cert['holds'] else 'DOES NOT hold'}: {verdicts(cert)}"]
    raw = cert.get("dmp")
    if raw is not None:
        lines.append(f"           unfiltered DMP over the envelope: {'holds' if raw['holds'] else 'does not hold'}"
                     f" - {verdicts(raw)}")
    return lines


# =========================================================================== loading

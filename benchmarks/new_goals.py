"""New goals, side by side: cdmp's default preset, the paper preset and movement_primitives (issue #16).

Every demonstration gets the same seeded new goals for every method: poses 10 cm along a random
axis and 30 degrees about a random axis (LASA: 30 % of the shape's extent along a random in-plane
direction). All runs start at rest from the demonstration's start, at its dt, and last
``RUN_LENGTH * max(tau_d, tau)`` (tau: cdmp's adapted time constant). Per run:

- ``shape``: RMSE between the run and the demonstration mapped by the similarity that takes its
  start and goal onto the new ones (both resampled by arc length; compare.py's shape error),
- ``peak``: peak speed / (demonstration's peak x goal-distance ratio x tau_d / tau): 1 is the
  demonstration's speed profile scaled onto the new goal and the method's own duration,
- ``at tau_d``: position / orientation error to the goal at t = tau_d,
- ``at phase end``: the same at the end of the method's own phase (cdmp: its tau; others: tau_d),
- ``end``: the same at the end of the run,
- ``repro``: RMSE of the reproduction (the demonstration's own start and goal, from rest).

:func:`split` names the tuning and held-out parts (defaults are tuned on the first only; see
docs/defaults.md and ``benchmarks/tune_defaults.py``).

Run: ``python benchmarks/compare.py --new-goals`` (tables to the terminal; ``--out FILE`` keeps them).
The tables of the last run are in docs/defaults.md.
"""

from __future__ import annotations

import math
import time

import numpy as np
from bench_core import (
    CdmpMethod,
    MpCartesianMethod,
    MpDMPMethod,
    Scenario,
    arclength_resample,
    hand_demo,
    lasa_demo,
    lasa_shapes,
    min_rotation,
    nominal,
    peak_speed,
    pos_rmse,
    robotasks_demo,
)

from cdmp import quaternion as Q

__all__ = ["split", "new_goal_runs", "summarise", "table", "TUNING_TASKS", "HELD_OUT_TASKS"]

OFFSET, ROTATION, LASA_FRACTION = 0.10, math.radians(30.0), 0.30
RUN_LENGTH = 1.5
#: RoboTasks9 tasks the defaults were tuned on (with LASA), and the ones held out of the tuning.
TUNING_TASKS = ("platestandingtolying", "matfolding", "scoop")
HELD_OUT_TASKS = ("openbox", "pouring", "bottle2shelf", "obstaclerotate", "pan2stove", "wineglass")


def split(part: str, demos_per_task: int = 9, lasa_per_shape: int = 1):
    """``[(group, kind, name, loader)]`` of the ``"tuning"`` or ``"held-out"`` part."""
    out = []
    if part == "tuning":
        out += [("LASA", "2d", f"{s}/{i}", (lambda s=s, i=i: lasa_demo(s, i)))
                for s in lasa_shapes() for i in range(lasa_per_shape)]
        tasks = TUNING_TASKS
    elif part == "held-out":
        tasks = HELD_OUT_TASKS
        out.append(("hand", "pose", "mia", hand_demo))
    else:
        raise ValueError(part)
    out += [("RoboTasks9", "pose", f"{t}/{i}", (lambda t=t, i=i: robotasks_demo(t, i)))
            for t in tasks for i in range(demos_per_task)]
    return out


def goals_for(demo, kind, rng, n):
    """``n`` seeded new goals ``(position, orientation or None)``."""
    out = []
    for _ in range(n):
        if kind == "pose":
            a, r = rng.normal(size=3), rng.normal(size=3)
            g = demo.position[-1] + OFFSET * a / np.linalg.norm(a)
            qg = Q.multiply(Q.from_rotation_vector(ROTATION * r / np.linalg.norm(r)), demo.orientation[-1])
        else:
            ang = rng.uniform(0, 2 * math.pi)
            ext = float(np.max(np.ptp(demo.position[:, :2], axis=0)))
            g = demo.position[-1] + LASA_FRACTION * ext * np.array([math.cos(ang), math.sin(ang), 0.0])
            qg = None
        out.append((g, qg))
    return out


def _shape(run_p, demo, g):
    p0 = demo.position[0]
    a, b = demo.position[-1] - p0, g - p0
    R = min_rotation(a, b)
    ref = p0 + np.linalg.norm(b) / np.linalg.norm(a) * Q.rotate(R[None, :], demo.position - p0)
    return pos_rmse(arclength_resample(run_p), arclength_resample(ref))


def methods(kind, N, cdmp_configs=None):
    """cdmp's default preset, the paper preset, movement_primitives (plus any ``cdmp_configs``:
    ``{label: fit kwargs}``)."""
    configs = cdmp_configs or {f"cdmp N={N}": {}, f"cdmp paper N={N}": {"preset": "paper"}}
    out = [CdmpMethod(N, label=lab, **kw) for lab, kw in configs.items()]
    out.append(MpCartesianMethod(N) if kind == "pose" else MpDMPMethod(N, n_dims=2))
    return out


def _tau(method, model, sc):
    if method.library != "cdmp":
        return sc.time_scale * model._bench_tau_d
    ori = model.has_orientation
    return float(model.rollout(start_position=sc.start_position, goal_position=sc.goal_position,
                               start_orientation=sc.start_orientation if ori else None,
                               goal_orientation=sc.goal_orientation if ori else None,
                               duration=sc.dt, dt=sc.dt).tau[0])


def new_goal_runs(demos, Ns=(10, 50), goals_per_demo=2, seed=0, cdmp_configs=None, log=print):
    """One record per (demo, goal, method)."""
    rng = np.random.default_rng(seed)
    rows = []
    for group, kind, name, load in demos:
        demo = load()
        ori = kind == "pose"
        dt = float(np.median(np.diff(demo.t)))
        goals = goals_for(demo, kind, rng, goals_per_demo)
        v_demo = float(np.max(np.linalg.norm(demo.velocity, axis=1)))
        for N in Ns:
            for m in methods(kind, N, cdmp_configs and cdmp_configs(N)):
                t0 = time.perf_counter()
                try:
                    model = m.fit(demo)
                except Exception as e:          # a configuration the demo cannot take (e.g. N)
                    log(f"  {m.label} on {name}: {type(e).__name__}: {e}")
                    continue
                fit_s = time.perf_counter() - t0
                rr = m.run(model, nominal(demo, orientation=ori))
                repro = pos_rmse(rr.position, demo.position)
                for g, qg in goals:
                    sc = Scenario(demo.position[0].copy(), g, 2, dt,
                                  demo.orientation[0].copy() if ori else None, qg)
                    tau = _tau(m, model, sc)
                    sc.n_steps = int(round(RUN_LENGTH * max(demo.duration, tau) / dt)) + 1
                    r = m.run(model, sc)
                    rec = dict(group=group, demo=name, method=m.label, library=m.library, N=N, tau=tau,
                               tau_d=demo.duration, fit_s=fit_s, shape=_shape(r.position, demo, g), repro=repro)
                    ratio = np.linalg.norm(g - demo.position[0]) / np.linalg.norm(demo.position[-1] - demo.position[0])
                    rec["peak"] = peak_speed(r.position, dt) / (v_demo * ratio * demo.duration / tau)
                    for key, t in (("tau_d", demo.duration), ("phase", tau), ("end", r.t[-1])):
                        k = min(int(round(t / dt)), len(r.t) - 1)
                        rec[f"p_{key}"] = float(np.linalg.norm(r.position[k] - g))
                        rec[f"o_{key}"] = (float(Q.angle_between(r.orientation[k], qg))
                                           if ori and r.orientation is not None else None)
                    rows.append(rec)
    return rows


def summarise(rows, reference="movement_primitives"):
    """Per method: medians / worst, and the share of runs no worse than the reference library
    (in position error at the phase end and at tau_d, and in shape)."""
    by = {}
    for r in rows:
        by.setdefault(r["method"], []).append(r)
    ref = {(r["demo"], r["N"], i): r for i, r in _indexed(rows) if r["library"] == reference}
    out = []
    for meth, rs in by.items():
        s = {"method": meth, "runs": len(rs)}
        for k in ("repro", "shape", "peak", "p_tau_d", "p_phase", "p_end", "o_tau_d", "o_phase", "o_end"):
            v = np.array([r[k] for r in rs if r[k] is not None], float)
            s[k] = (float(np.median(v)), float(np.max(v))) if v.size else None
        if rs[0]["library"] != reference:
            pairs = [(r, ref.get((r["demo"], r["N"], i))) for i, r in _indexed(rs)]
            pairs = [(a, b) for a, b in pairs if b is not None]
            if pairs:
                for k in ("p_phase", "p_tau_d", "shape", "repro"):
                    s[f"vs_{k}"] = float(np.mean([a[k] <= b[k] * (1 + 1e-9) + 1e-12 for a, b in pairs]))
        out.append(s)
    return out


def _indexed(rows):
    """``(goal index within its (demo, N, method), row)``: pairs runs of the same goal."""
    seen = {}
    for r in rows:
        key = (r["demo"], r["N"], r["method"])
        i = seen.get(key, 0)
        seen[key] = i + 1
        yield i, r


def table(summary, title):
    def mw(x, scale=1.0, nd=3):
        return "—" if x is None else f"{x[0] * scale:.{nd}g} / {x[1] * scale:.{nd}g}"

    def pct(s, k):
        return "—" if k not in s else f"{100 * s[k]:.0f} %"
    lines = [f"### {title}", "",
             "| method | runs | reproduction RMSE mm (median / worst) | shape mm | peak ratio "
             "| pos. error at phase end mm | at tau_d mm | end mm | orient. at phase end mrad "
             "| no worse than mp: phase end / tau_d / shape / reproduction |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for s in summary:
        lines.append(f"| {s['method']} | {s['runs']} | {mw(s['repro'], 1e3)} | {mw(s['shape'], 1e3)} | {mw(s['peak'])} | "
                     f"{mw(s['p_phase'], 1e3)} | {mw(s['p_tau_d'], 1e3)} | {mw(s['p_end'], 1e3)} | "
                     f"{mw(s['o_phase'], 1e3)} | {pct(s, 'vs_p_phase')} / {pct(s, 'vs_p_tau_d')} / "
                     f"{pct(s, 'vs_shape')} / {pct(s, 'vs_repro')} |")
    return "\n".join(lines)

"""Benchmark of cdmp.certify (issue 5, items 2 and 4).

Prints tables:

1. the exact-vertex certificate over the 64 vertices of start_box x goal_box for N = 30
   (target < 1 s), as the exact 8-pair reduction and as all 64 rollouts, against a baseline of
   64 plain ``CompositeDMP.rollout`` calls in the same process;
2. the searched parts (orientation, moving goal): sampling and search times;
3. item 2 in full: the certified exact peak at dt against CDMP_BENCH_SCENARIOS (default 10 000)
   seeded random scenarios from inside the envelope, rolled out independently with
   ``CompositeDMP.rollout`` at dt/10;
4. issue 14: the default search against seeded uniform sampling (``method="sampling"``) at equal
   rollout budget (``samples`` chosen so that both certificates roll out as many scenarios), at the
   default dt = 1 ms, on several envelopes: peak found and seconds.

Run from the repository root: ``python benchmarks/bench_certify.py``.
Environment: CDMP_BENCH_SCENARIOS (int, default 10000), CDMP_BENCH_SKIP_ITEM2=1 to skip table 3,
CDMP_BENCH_ONLY=4 (comma-separated table numbers) to run only some tables.
"""

import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import cdmp  # noqa: E402
from cdmp.io import data_dir  # noqa: E402
from cdmp.verification.certify import certify  # noqa: E402

BOTTLE = str(data_dir() / "robotasks9" / "bottle2shelf.npy")


def best_of(f, n=3):
    ts, out = [], None
    for _ in range(n):
        t0 = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t0)
    return min(ts), out


def envelope(m, dp=0.01, dg=0.05, **kw):
    p0, g = m.start_position, m.goal_position
    return cdmp.Envelope(start_box=(p0 - dp, p0 + dp), goal_box=(g - dg, g + dg), **kw)


def table1(demo):
    print("\n## 1. exact-vertex certificate, 64 vertices (start_box x goal_box), N = 30, dt = 1 ms, "
          "horizon 1.5 tau\n")
    print(f"{'model':14s} {'what':44s} {'rollouts':>8s} {'seconds':>8s} {'peak m/s':>10s}")
    for name, d in (("position-only", cdmp.Demonstration(demo.t, demo.position)), ("composite", demo)):
        table1_rows(name, cdmp.fit(d, n_basis=30, tau_adaptation=False))


def table1_rows(name, m):
    env = envelope(m, time_scale=(1.0, 2.0))
    lim = cdmp.Limits(linear_velocity=0.25)
    certify(m, lim, env, dt=1e-3)                  # warm-up: compile / load the cached code
    t8, c8 = best_of(lambda: certify(m, lim, env, dt=1e-3))
    t64, c64 = best_of(lambda: certify(m, lim, env, dt=1e-3, vertex_mode="all"), n=1)
    verts = env.vertices(m.start_position, m.goal_position)
    verts = [v for v in verts if v["time_scale"] == 1.0]

    def baseline():
        pk = 0.0
        for v in verts:
            tr = m.rollout(start_position=v["start_position"], goal_position=v["goal_position"],
                           time_scale=1.0, dt=1e-3, duration=1.5 * m.tau_d)
            pk = max(pk, tr.speed.max())
        return pk
    tb, pb = best_of(baseline, n=1)
    print(f"{name:14s} {'certify, exact 8-pair reduction (default)':44s} {c8.n_scenarios:8d} {t8:8.3f} "
          f"{c8.peak['linear_velocity']:10.6f}")
    print(f"{'':14s} {'certify, vertex_mode=all':44s} {c64.n_scenarios:8d} {t64:8.3f} "
          f"{c64.peak['linear_velocity']:10.6f}")
    print(f"{'':14s} {'baseline: 64 x rollout(), sampled max only':44s} {len(verts):8d} {tb:8.3f} "
          f"{pb:10.6f}")


def table2(demo):
    print("\n## 2. searched parts (composite N = 30, goal rotation 0.3 rad, goal speed 0.05 m/s, "
          "kappa in [1, 2])\n")
    print(f"{'dt s':>6s} {'search_dt':>9s} {'samples':>7s} {'evals':>6s} {'scen.':>6s} {'sampling s':>10s} "
          f"{'search s':>9s} {'total s':>8s}  verdicts")
    m = cdmp.fit(demo, n_basis=30)
    env = envelope(m, time_scale=(1.0, 2.0), goal_rotation=0.3, goal_speed=0.05)
    lim = cdmp.Limits(linear_velocity=0.25, angular_velocity=1.0)
    for dt, sdt, samples, evals in ((0.01, 0.01, 256, 240), (0.001, None, 64, 120), (0.001, 0.001, 64, 120)):
        c = certify(m, lim, env, dt=dt, search_dt=sdt, samples=samples, search_evals=evals)
        s = c.seconds
        v = ", ".join(f"{k}: {c.verdict[k]} ({c.method[k]}, peak {c.peak[k]:.4g})" for k in c.verdict)
        sd = "default" if sdt is None else f"{sdt:g}"
        print(f"{dt:6g} {sd:>9s} {samples:7d} {evals:6d} {c.n_scenarios:6d} {s.get('sampling', 0):10.2f} "
              f"{s.get('search', 0):9.2f} {s['total']:8.2f}  {v}")


def table3(demo, n):
    print(f"\n## 3. item 2: exact peak at dt = 10 ms vs {n} seeded random scenarios at dt = 1 ms "
          "(position part, N = 30)\n")
    m = cdmp.fit(cdmp.Demonstration(demo.t, demo.position), n_basis=30, tau_adaptation=False)
    env = envelope(m, time_scale=(1.0, 1.5))
    dt = 0.01
    c = certify(m, cdmp.Limits(linear_velocity=1.0, linear_acceleration=10.0), env, dt=dt)
    rng = np.random.default_rng(2024)
    t0 = time.perf_counter()
    wv = wa = 0.0
    above = 0
    for sc in env.sample(rng, n, m.start_position, m.goal_position):
        tr = m.rollout(start_position=sc["start_position"], goal_position=sc["goal_position"],
                       time_scale=sc["time_scale"], dt=dt / 10, duration=1.5 * sc["time_scale"] * m.tau_d)
        sv, sa = tr.speed.max(), np.linalg.norm(tr.acceleration, axis=1).max()
        above += (sv > c.peak["linear_velocity"]) or (sa > c.peak["linear_acceleration"])
        wv, wa = max(wv, sv), max(wa, sa)
    el = time.perf_counter() - t0
    print(f"{'quantity':20s} {'certified peak':>15s} {'max of samples':>15s} {'ratio':>8s}")
    print(f"{'|v| m/s':20s} {c.peak['linear_velocity']:15.8f} {wv:15.8f} {wv / c.peak['linear_velocity']:8.5f}")
    print(f"{'|a| m/s^2':20s} {c.peak['linear_acceleration']:15.8f} {wa:15.8f} "
          f"{wa / c.peak['linear_acceleration']:8.5f}")
    print(f"scenarios above the certified peak: {above} of {n}; sampling took {el:.1f} s "
          f"({1e3 * el / n:.1f} ms per scenario); certificate took {c.seconds['total']:.3f} s")
    return above


def equal_budget_sampling(m, lim, env, c, **kw):
    """``method="sampling"`` rolling out as many scenarios as certificate ``c`` (the sampling's own
    re-checks at dt are part of its count: ``samples`` is adjusted until the counts agree)."""
    name = next(k for k in c.method if c.method[k] == "search")
    d = c.assumptions["details"][name]
    samples = c.n_scenarios - (d["budget"]["sampling"] - d["sampling"]["uniform"])
    for _ in range(6):
        t0 = time.perf_counter()
        s = certify(m, lim, env, method="sampling", samples=max(0, samples), **kw)
        ts = time.perf_counter() - t0
        if s.n_scenarios == c.n_scenarios:
            break
        samples += c.n_scenarios - s.n_scenarios
    return s, ts


def table4(demo):
    print("\n## 4. default search vs seeded uniform sampling at equal rollout budget (dt = 1 ms, seed 0)\n")
    from cdmp.app import builtin
    box = lambda c, d: (np.asarray(c) - d, np.asarray(c) + d)
    f7 = cdmp.fit(builtin.demonstration("paper_fig7"), n_basis=20)
    f6 = cdmp.fit(builtin.demonstration("paper_fig6"), n_basis=20)
    bot = cdmp.fit(demo, n_basis=30, tau_adaptation=False)
    pour = cdmp.fit(cdmp.Demonstration.from_robotasks(str(data_dir() / "robotasks9" / "pouring.npy"), index=0),
                    n_basis=30)
    L = cdmp.Limits
    cases = [
        ("default problem (fig7 N=20): goal box, kappa 1-1.5, goal speed 0.04", f7,
         L(linear_velocity=0.25, angular_velocity=1.0, linear_acceleration=1.0, angular_acceleration=5.0),
         cdmp.Envelope(goal_box=([0.53, 0.10, 0.33], [0.57, 0.14, 0.37]), time_scale=(1.0, 1.5), goal_speed=0.04)),
        ("fig7: goal box +-2 cm, goal rotation 0.4, kappa 1-1.5", f7, L(angular_velocity=2.0),
         cdmp.Envelope(goal_box=box(f7.goal_position, 0.02), goal_rotation=0.4, time_scale=(1.0, 1.5))),
        ("fig6: goal rotation 1.0, goal speed 0.05", f6, L(linear_velocity=0.25, angular_velocity=5.0),
         cdmp.Envelope(goal_rotation=1.0, goal_speed=0.05)),
        ("bottle2shelf N=30: start box +-2 cm, goal rotation 0.6, kappa 1-1.3", bot, L(angular_velocity=1.0),
         cdmp.Envelope(start_box=box(bot.start_position, 0.02), goal_rotation=0.6, time_scale=(1.0, 1.3))),
        ("pouring N=30: goal box +-5 cm, rotation 0.6, speed 0.08, kappa 1-2", pour,
         L(linear_velocity=0.25, angular_velocity=1.0),
         cdmp.Envelope(goal_box=box(pour.goal_position, 0.05), goal_rotation=0.6, goal_speed=0.08,
                       time_scale=(1.0, 2.0))),
    ]
    print(f"{'envelope':68s} {'limit':20s} {'rollouts':>8s} {'search peak':>11s} {'s':>6s} "
          f"{'sampling peak':>13s} {'s':>6s} {'search - sampling':>17s}")
    for name, m, lim, env in cases:
        certify(m, lim, env, dt=0.01, samples=1, search_evals=1)     # warm-up: compile / load the code
        t0 = time.perf_counter()
        c = certify(m, lim, env)
        tc = time.perf_counter() - t0
        s, ts = equal_budget_sampling(m, lim, env, c)
        for i, k in enumerate(k for k in c.method if c.method[k] == "search"):
            first = i == 0
            print(f"{name if first else '':68s} {k:20s} {c.n_scenarios:8d} {c.peak[k]:11.6f} "
                  f"{f'{tc:6.2f}' if first else '':>6s} {s.peak[k]:13.6f} {f'{ts:6.2f}' if first else '':>6s} "
                  f"{100 * (c.peak[k] / s.peak[k] - 1):+16.2f}%")


if __name__ == "__main__":
    demo = cdmp.Demonstration.from_robotasks(BOTTLE, index=0)
    backend = cdmp.fit(demo, n_basis=30).compiled("step").backend
    print(f"cdmp.certify benchmark; bottle2shelf demo 0 ({demo.duration:g} s); {backend} CasADi code; "
          f"{os.cpu_count()} cores")
    only = set(os.environ.get("CDMP_BENCH_ONLY", "1,2,3,4").split(","))
    if "1" in only:
        table1(demo)
    if "2" in only:
        table2(demo)
    if "4" in only:
        table4(demo)
    if "3" in only and not os.environ.get("CDMP_BENCH_SKIP_ITEM2"):
        n = int(os.environ.get("CDMP_BENCH_SCENARIOS", "10000"))
        bad = table3(demo, n)
        if bad:
            raise SystemExit(f"FAILED: {bad} scenarios exceed the certified peak")

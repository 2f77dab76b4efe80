"""Benchmark: constrained fitting (cdmp.fit(method="nlp")) on the real pouring demonstration.

RoboTasks9 pouring demo 0 (Franka, cm -> m, 1000 samples over 10 s), replayed twice as fast
(time_scale 0.5) with v_max = 0.25 m/s (lstsq peaks at ~0.32-0.39 m/s), N = 10 and 30, with and
without an envelope of 8 vertices (goal box +-10 cm, time scale 0.5).

Paths:
- ``QP``       position-only problem, OSQP cutting planes (solver="auto"),
- ``NLP-pos``  the same problem by IPOPT (solver="ipopt"): the baseline of the QP, same process,
- ``NLP-ori``  composite problem with omega_max = 80 % of the lstsq peak as well: QP for the
               position part + sequential convex programming (the same cut QP) for the
               orientation part.

The first table fixes the scenario set (``verify_samples=0``: no envelope check, so QP and IPOPT
solve the same problem). Columns: ``solve`` = solver time only (QP rounds / IPOPT incl. screening rounds), ``total`` =
the whole fit_constrained call (affine rollouts, dense verification at dt/10, RMSE), medians of
``REPEAT`` runs after one warm-up run (which also compiles the step Jacobians once per structure).

Second table (issue #14): envelopes with moving and rotating goals, composite fits (v and/or
omega limits at 90-93 % of the lstsq peak, N = 10): fit time, exchange rounds and scenarios the
envelope check added, the dense check of the result (40 seeded goal directions / rotations at
dt = 1 ms: peak / limit), what ``cdmp.certify`` says of the result (and of the lstsq weights),
the RMSE cost of the limit; and the time to report an infeasible angular limit. ``fit s`` is
wall-clock, ``cpu s`` this process's CPU time (``time.process_time``), which the other jobs of a
shared machine disturb less.

Run from the repository root:  python benchmarks/bench_constrained.py [--envelope-only]
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")      # 2-core machine: no BLAS thread thrash

import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402

import cdmp  # noqa: E402
from cdmp.fitting import constrained as C  # noqa: E402
from cdmp.io import data_dir  # noqa: E402

DATA = str(data_dir() / "robotasks9" / "pouring.npy")
KAPPA, V_MAX, REPEAT = 0.5, 0.25, 3


def run(model, demo, limits, envelope, solver):
    # verify_samples=0: the QP-vs-IPOPT comparison on the same fixed scenario set (the vertices);
    # the envelope check would add tasks round by round (second table)
    m = C.fit_constrained(model, demo, limits, time_scale=KAPPA, envelope=envelope, solver=solver,
                          verify_samples=0)
    return m


def iters(fi):
    out = []
    for part, d in fi["solver"].items():
        if "qp_rounds" in d:
            out.append(f"{part[:3]} {d['seconds']:.3f} s: scp {d['iterations']} it, {d['qp_rounds']} cut rounds")
        elif "rounds" in d:
            out.append(f"{part[:3]} {d['seconds']:.3f} s: osqp {d['iterations']} it, {d['osqp_solves']} solves, "
                       f"{d['rounds']} rounds, {d['cuts']} cuts")
        else:
            out.append(f"{part[:3]} {d['seconds']:.3f} s: ipopt {d['iterations']} it")
    return "; ".join(out)


def _dense_check(model, env, lim, rng, n=40):
    """Largest peak / limit over ``n`` seeded tasks on the spheres of the goal velocity and rotation."""
    from cdmp import quaternion as Q
    worst = 0.0
    for _ in range(n):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        kw = dict(time_scale=env.time_scale[0], dt=1e-3)
        if env.goal_speed > 0:
            T = rng.uniform(0.2, 1.5) * env.time_scale[0] * model.tau_d
            kw.update(goal_velocity=env.goal_speed * d, goal_motion_duration=T,
                      duration=1.5 * env.time_scale[0] * model.tau_d + T)
        if env.goal_rotation > 0:
            r = rng.normal(size=3)
            kw["goal_orientation"] = Q.multiply(Q.from_rotation_vector(env.goal_rotation * r / np.linalg.norm(r)),
                                                model.goal_orientation)
        if env.goal_box is not None:
            lo, hi = env.goal_box
            kw["goal_position"] = lo + (hi - lo) * (rng.random(3) < 0.5)
        tr = model.rollout(**kw)
        pk = {"linear_velocity": tr.speed.max(), "angular_velocity": tr.angular_speed.max(),
              "linear_acceleration": np.linalg.norm(tr.acceleration, axis=1).max()}
        worst = max(worst, max(pk[k] / b for k, b in lim.items()))
    return worst


def envelope_rows():
    demo = cdmp.Demonstration.from_robotasks(DATA, index=0)
    lc = cdmp.fit(demo, n_basis=10)
    tr = lc.rollout(time_scale=KAPPA)
    v, w = tr.speed.max(), tr.angular_speed.max()
    g = lc.goal_position
    cases = [
        ("goal speed 0.05", cdmp.Envelope(goal_speed=0.05, time_scale=KAPPA), cdmp.Limits(linear_velocity=0.93 * v)),
        ("goal rotation 0.3", cdmp.Envelope(goal_rotation=0.3, time_scale=KAPPA),
         cdmp.Limits(angular_velocity=0.9 * w)),
        ("8 vert 2cm + speed", cdmp.Envelope(goal_box=(g - 0.02, g + 0.02), time_scale=KAPPA, goal_speed=0.05),
         cdmp.Limits(linear_velocity=0.93 * v, angular_velocity=0.9 * w)),
        ("8 vert 10cm + speed", cdmp.Envelope(goal_box=(g - 0.1, g + 0.1), time_scale=KAPPA, goal_speed=0.05),
         cdmp.Limits(linear_velocity=0.93 * v, angular_velocity=0.9 * w)),
        ("box+k+speed+rot", cdmp.Envelope(goal_box=(g - 0.02, g + 0.02), goal_rotation=0.2, time_scale=(KAPPA, 0.7),
                                          goal_speed=0.03),
         cdmp.Limits(linear_velocity=0.9 * v, angular_velocity=0.9 * w)),
    ]
    cdmp.fit(demo, n_basis=10, method="nlp", time_scale=KAPPA, limits=cases[0][2], envelope=cases[0][1])  # warm-up
    rows, check_dt = [], None
    for name, env, lim in cases:
        t0, c0 = time.perf_counter(), time.process_time()
        m = cdmp.fit(demo, n_basis=10, method="nlp", time_scale=KAPPA, limits=lim, envelope=env)
        t_fit, c_fit = time.perf_counter() - t0, time.process_time() - c0
        fi = m.fit_info
        ec = fi["envelope_check"]
        check_dt = fi.get("check_dt")
        dense = _dense_check(m, env, lim, np.random.default_rng(0))
        dense_ls = _dense_check(lc, env, lim, np.random.default_rng(0))
        t0 = time.perf_counter()
        cert = cdmp.certify(m, lim, env)
        t_cert = time.perf_counter() - t0
        cert_ls = cdmp.certify(lc, lim, env)
        ro = fi["rmse_orientation"]
        rows.append((name, t_fit, c_fit, len(ec["rounds"]), ec["added_scenarios"], fi["n_scenarios"], dense, dense_ls,
                     "holds" if cert.holds else "FAILS", t_cert, "holds" if cert_ls.holds else "fails",
                     fi["rmse_position"] * 1e3, fi["rmse_position_lstsq"] * 1e3,
                     None if ro is None else ro * 1e3, None if ro is None else fi["rmse_orientation_lstsq"] * 1e3))
    lim = cdmp.Limits(angular_velocity=0.1 * w)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        cdmp.fit(demo, n_basis=10, method="nlp", time_scale=KAPPA, limits=lim)
        infeasible = "no error (defect)"
    except cdmp.InfeasibleLimitsError as e:
        infeasible = (f"InfeasibleLimitsError, smallest {e.smallest_feasible['angular_velocity']:.4f} rad/s, "
                      f"time_scale >= {e.feasible_time_scale:.3f}")
    t_inf, c_inf = time.perf_counter() - t0, time.process_time() - c0
    print(f"\npouring demo 0, N = 10, time_scale {KAPPA}; v = 90-93 % and omega = 90 % of the lstsq peaks "
          f"({v:.4f} m/s, {w:.4f} rad/s); grid dt 0.01 s, envelope check dt {check_dt} s, verify dt 0.001 s")
    hdr = (f"{'envelope':<20}{'fit s':>7}{'cpu s':>7}{'rounds':>7}{'added':>6}{'scen':>5}{'dense/lim':>10}"
           f"{'lstsq':>7}{'certify':>8}{'s':>6}{'lstsq':>7}{'rmse mm':>8}{'lstsq':>7}{'mrad':>7}{'lstsq':>7}")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        ro = "" if r[13] is None else f"{r[13]:7.2f}{r[14]:7.2f}"
        print(f"{r[0]:<20}{r[1]:7.2f}{r[2]:7.2f}{r[3]:7d}{r[4]:6d}{r[5]:5d}{r[6]:10.5f}{r[7]:7.3f}{r[8]:>8}{r[9]:6.2f}"
              f"{r[10]:>7}{r[11]:8.2f}{r[12]:7.2f}{ro}")
    print(f"infeasible omega (10 % of the lstsq peak): {t_inf:.2f} s ({c_inf:.2f} s cpu) to {infeasible}")


def main():
    if "--envelope-only" in sys.argv:
        return envelope_rows()
    demo = cdmp.Demonstration.from_robotasks(DATA, index=0)
    demo_p = cdmp.Demonstration(demo.t, demo.position)
    rows = []
    for N in (10, 30):
        lp = cdmp.fit(demo_p, n_basis=N)
        lc = cdmp.fit(demo, n_basis=N)
        wmax = 0.8 * lc.rollout(time_scale=KAPPA).angular_speed.max()
        g = lp.goal_position
        for env_name, env in (("none", None),
                              ("8 vertices", cdmp.Envelope(goal_box=(g - 0.1, g + 0.1), time_scale=KAPPA))):
            weights = {}
            for path, model, dm, lim, solver in (
                    ("QP", lp, demo_p, cdmp.Limits(linear_velocity=V_MAX), "auto"),
                    ("NLP-pos", lp, demo_p, cdmp.Limits(linear_velocity=V_MAX), "ipopt"),
                    ("NLP-ori", lc, demo, cdmp.Limits(linear_velocity=V_MAX, angular_velocity=wmax), "auto")):
                run(model, dm, lim, env, solver)                      # warm-up (and compile)
                reps = REPEAT if path != "NLP-ori" or env is None else 1
                fis, tot = [], []
                for _ in range(reps):
                    t0 = time.perf_counter()
                    m = run(model, dm, lim, env, solver)
                    tot.append(time.perf_counter() - t0)
                    fis.append(m.fit_info)
                fi = fis[-1]
                weights[path] = m.weights_position
                pk = fi["peak_envelope"] if env is not None else fi["peak_nominal"]
                rows.append(dict(path=path, N=N, env=env_name, scen=fi["n_scenarios"],
                                 solve=statistics.median(f["seconds_solve"] for f in fis),
                                 build=statistics.median(f["seconds_build"] for f in fis),
                                 total=statistics.median(tot), iters=iters(fi),
                                 v=pk["linear_velocity"], w=pk.get("angular_velocity"),
                                 rmse=fi["rmse_position"] * 1000, rmse_ls=fi["rmse_position_lstsq"] * 1000,
                                 ref=fi["refinements"]))
            d = np.abs(weights["QP"] - weights["NLP-pos"]).max() / np.abs(weights["NLP-pos"]).max()
            rows.append(dict(path="QP vs NLP-pos", N=N, env=env_name, diff=d))
    print(f"pouring demo 0, time_scale {KAPPA}, v_max {V_MAX} m/s, grid dt 0.01 s, verify dt 0.001 s, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")
    hdr = (f"{'path':<14}{'N':>3} {'envelope':<11}{'scen':>5}{'solve s':>9}{'build s':>9}{'total s':>9}"
           f"{'peak v':>9}{'peak w':>8}{'rmse mm':>9}{'lstsq':>7}{'ref':>4}  iterations")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        if "diff" in r:
            print(f"{r['path']:<14}{r['N']:>3} {r['env']:<11} max relative weight difference {r['diff']:.2e}")
            continue
        w = "" if r["w"] is None else f"{r['w']:.4f}"
        print(f"{r['path']:<14}{r['N']:>3} {r['env']:<11}{r['scen']:>5}{r['solve']:>9.3f}{r['build']:>9.3f}"
              f"{r['total']:>9.3f}{r['v']:>9.4f}{w:>8}{r['rmse']:>9.2f}{r['rmse_ls']:>7.2f}{r['ref']:>4}  "
              f"{r['iters']}")
    envelope_rows()


if __name__ == "__main__":
    main()

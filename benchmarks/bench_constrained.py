"""Benchmark: constrained fitting (cdmp.fit(method="nlp")) on the real pouring demonstration.

RoboTasks9 pouring demo 0 (Franka, cm -> m, 1000 samples over 10 s), replayed twice as fast
(time_scale 0.5) with v_max = 0.25 m/s (lstsq peaks at ~0.32-0.39 m/s), N = 10 and 30, with and
without an envelope of 8 vertices (goal box +-10 cm, time scale 0.5).

Paths:
- ``QP``       position-only problem, OSQP cutting planes (solver="auto"),
- ``NLP-pos``  the same problem by IPOPT (solver="ipopt"): the baseline of the QP, same process,
- ``NLP-ori``  composite problem with omega_max = 80 % of the lstsq peak as well: QP for the
               position part + IPOPT for the orientation part.

Columns: ``solve`` = solver time only (QP rounds / IPOPT incl. screening rounds), ``total`` =
the whole fit_constrained call (affine rollouts, dense verification at dt/10, RMSE), medians of
``REPEAT`` runs after one warm-up run (which also compiles the step Jacobians once per structure).

Run from the repository root:  python benchmarks/bench_constrained.py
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
    m = C.fit_constrained(model, demo, limits, time_scale=KAPPA, envelope=envelope, solver=solver)
    return m


def iters(fi):
    out = []
    for part, d in fi["solver"].items():
        if "rounds" in d:
            out.append(f"{part[:3]} {d['seconds']:.3f} s: osqp {d['iterations']} it, {d['osqp_solves']} solves, "
                       f"{d['rounds']} rounds, {d['cuts']} cuts")
        else:
            out.append(f"{part[:3]} {d['seconds']:.3f} s: ipopt {d['iterations']} it")
    return "; ".join(out)


def main():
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


if __name__ == "__main__":
    main()

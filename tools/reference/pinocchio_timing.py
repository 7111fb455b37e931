#!/usr/bin/env python3
"""Time Pinocchio's dynamics for HyQ on a free-flyer root, one thread.

The reference number for the performance goals of issues 4 and 6: gnms's generated HyQ
f + A_c + B_c must beat Pinocchio's analytical ABA derivatives (`computeABADerivatives` plus
`aba`), and issue 6 asks for at most half their time, measured in the same session.

Each function is called in a tight Python loop of `--inner` calls over a small pool of
random states; the time per call is the median over `--repeats` such loops. The Python call
overhead (argument conversion) is included in every number; `python_overhead_us` times
`pin.neutral(model)`, a call that does almost nothing, as an estimate of it. The machine may
be shared: the minimum over repeats (`*_min_us`) is the least disturbed figure.

Usage (from the repository root):
    OMP_NUM_THREADS=1 taskset -c 0 python3 tools/reference/pinocchio_timing.py [--json out.json]

On a machine shared with other work, many short loops (`--inner 200 --repeats 300`, no taskset,
which would share one core with the load) give a stable minimum; compare it with the minimum of
the generated code's timing taken the same way (the committed json was measured so, load 4.2).
"""

import argparse
import json
import os
import platform
import statistics
import subprocess
import time

import numpy as np
import pinocchio as pin

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


def states(model, n, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
        # randomConfiguration normalises the quaternion part of the free flyer.
        v = rng.normal(size=model.nv)
        a = rng.normal(size=model.nv)
        tau = np.concatenate([np.zeros(6), rng.uniform(-60, 60, model.nv - 6)])
        out.append((q, v, a, tau))
    return out


def time_us(fn, pool, inner, repeats):
    """Median over repeats of the mean time per call (microseconds)."""
    for q, v, a, tau in pool:  # warm up
        fn(q, v, a, tau)
    samples = []
    m = len(pool)
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i in range(inner):
            q, v, a, tau = pool[i % m]
            fn(q, v, a, tau)
        samples.append((time.perf_counter() - t0) / inner * 1e6)
    return statistics.median(samples), min(samples)


def cpu_model():
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    return platform.processor()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--urdf", default=os.path.join(REPO, "models", "hyq.urdf"))
    ap.add_argument("--inner", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--json", default=None, help="also write the results to this file")
    args = ap.parse_args()

    model = pin.buildModelFromUrdf(args.urdf, pin.JointModelFreeFlyer())
    data = model.createData()
    pool = states(model, 16, 7)

    funcs = {
        "python_overhead_us": lambda q, v, a, tau: pin.neutral(model),
        "rnea_us": lambda q, v, a, tau: pin.rnea(model, data, q, v, a),
        "crba_us": lambda q, v, a, tau: pin.crba(model, data, q),
        "aba_us": lambda q, v, a, tau: pin.aba(model, data, q, v, tau),
        "rnea_derivatives_us": lambda q, v, a, tau: pin.computeRNEADerivatives(model, data, q, v, a),
        "aba_derivatives_us": lambda q, v, a, tau: pin.computeABADerivatives(model, data, q, v, tau),
    }

    def aba_and_derivatives(q, v, a, tau):
        pin.aba(model, data, q, v, tau)
        pin.computeABADerivatives(model, data, q, v, tau)

    funcs["aba_plus_aba_derivatives_us"] = aba_and_derivatives

    results = {"robot": "HyQ, free-flyer root (nq = %d, nv = %d)" % (model.nq, model.nv),
               "urdf": os.path.relpath(args.urdf, REPO),
               "pinocchio_version": pin.__version__,
               "cpu": cpu_model(),
               "threads": "one (Python loop; set OMP_NUM_THREADS=1 and pin with taskset)",
               "load_average_1min_before": round(os.getloadavg()[0], 2),
               "inner_calls": args.inner, "repeats": args.repeats,
               "statistic": "median over repeats of the mean time per call; min in *_min",
               "times": {}}
    for name, fn in funcs.items():
        med, lo = time_us(fn, pool, args.inner, args.repeats)
        results["times"][name] = round(med, 3)
        results["times"][name.replace("_us", "_min_us")] = round(lo, 3)
        print(f"{name:30s} {med:8.3f} us (min {lo:.3f})")
    print(f"Pinocchio {pin.__version__}, {results['cpu']}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=1)
            fh.write("\n")


if __name__ == "__main__":
    main()

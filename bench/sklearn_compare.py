#!/usr/bin/env python3
"""scikit-learn side of the training-speed benchmark (bench/run_train_bench.sh).

Trains MLPRegressor with the same architecture as softgrasp's inverse model (6-25-25-4, logistic hidden
units; sklearn's regression output is always identity) on OUTDIR/train.csv, with the inputs min-max
normalised on the training split (eq. 8) like the Rust trainer, until the RMSE on OUTDIR/test.csv reaches
TARGET (rad) or MAX_SECONDS of fitting pass. Prints one JSON line per solver. Only fit time is counted;
the test evaluations between chunks are not.
  usage: sklearn_compare.py OUTDIR TARGET [MAX_SECONDS] [SOLVERS=lbfgs,adam]
"""
import json
import sys
import time
import warnings

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.neural_network import MLPRegressor


def load(path):
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    return data[:, :6], data[:, 6:]


def main():
    outdir, target = sys.argv[1], float(sys.argv[2])
    max_seconds = float(sys.argv[3]) if len(sys.argv) > 3 else 120.0
    solvers = (sys.argv[4] if len(sys.argv) > 4 else "lbfgs,adam").split(",")
    xtr, ytr = load(f"{outdir}/train.csv")
    xte, yte = load(f"{outdir}/test.csv")
    lo, hi = xtr.min(axis=0), xtr.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    xtr, xte = (xtr - lo) / span, (xte - lo) / span
    warnings.filterwarnings("ignore", category=ConvergenceWarning)
    for solver in solvers:
        fit_time, iters, best = 0.0, 0, float("inf")
        if solver == "adam":
            # partial_fit keeps Adam's moments across calls: one call = one epoch.
            net = MLPRegressor(hidden_layer_sizes=(25, 25), activation="logistic", solver="adam",
                               batch_size=64, learning_rate_init=0.003, random_state=1)
            step = lambda: net.partial_fit(xtr, ytr)
            per_call = 1
        elif solver == "lbfgs":
            # warm_start continues from the weights; each call runs 25 more L-BFGS iterations.
            per_call = 25
            net = MLPRegressor(hidden_layer_sizes=(25, 25), activation="logistic", solver="lbfgs",
                               max_iter=per_call, max_fun=10**9, tol=0.0, warm_start=True, random_state=1)
            step = lambda: net.fit(xtr, ytr)
        else:
            raise SystemExit(f"unknown solver {solver!r}")
        while fit_time < max_seconds:
            t0 = time.perf_counter()
            step()
            fit_time += time.perf_counter() - t0
            iters += per_call
            rmse = float(np.sqrt(np.mean((net.predict(xte) - yte) ** 2)))
            best = min(best, rmse)
            if best <= target:
                break
        print(json.dumps({"impl": "sklearn", "optimizer": solver, "seconds": round(fit_time, 3),
                          "epochs": iters, "best_test_rmse": round(best, 6), "reached": best <= target}))
        sys.stdout.flush()


if __name__ == "__main__":
    main()

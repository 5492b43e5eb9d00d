#!/usr/bin/env python3
"""scikit-learn side of the training-speed benchmark (bench/run_train_bench.sh).

Trains MLPRegressor with the same architecture as softgrasp's inverse model (6-25-25-4, logistic hidden
units; sklearn's regression output is always identity) on OUTDIR/train.csv, with the inputs min-max
normalised on the training split (eq. 8) like the Rust trainer, until the RMSE on OUTDIR/test.csv reaches
TARGET (rad) or MAX_SECONDS of fitting pass. Prints one JSON line per solver.

Each solver runs as ONE uninterrupted `fit` (sklearn's own epoch loop / scipy's L-BFGS, no restarts, no
`partial_fit` overhead, sklearn's early stopping and tolerance switched off): a probe subclass measures
the test RMSE after every epoch (Adam) or every loss evaluation (L-BFGS) and stops the fit once it
reaches TARGET. The probe's own evaluation time is subtracted, so only fitting is counted.
  usage: sklearn_compare.py OUTDIR TARGET [MAX_SECONDS] [SOLVERS=lbfgs,adam:64:0.003,adam:64:0.01,adam:64:0.03,adam:200:0.001] [DTYPES=float64,float32]
A solver is `lbfgs` or `adam:BATCH:LEARNING_RATE`; every solver runs once per dtype (MLPRegressor keeps
float32 data in float32 since scikit-learn 1.1, so softgrasp's f32 minibatch passes meet sklearn's own f32).
"""
import json
import sys
import time
import warnings

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.neural_network import MLPRegressor


class Stop(Exception):
    pass


class Probe(MLPRegressor):
    """MLPRegressor that checks the test RMSE as it trains and stops at the target."""

    def setup(self, xte, yte, target, max_seconds):
        self.xte, self.yte, self.target, self.max_seconds = xte, yte, target, max_seconds
        self.best, self.probe_time, self.evals, self.start = float("inf"), 0.0, 0, time.perf_counter()
        return self

    def _probe(self):
        t0 = time.perf_counter()
        rmse = float(np.sqrt(np.mean((self.predict(self.xte) - self.yte) ** 2)))
        self.best = min(self.best, rmse)
        self.evals += 1
        self.probe_time += time.perf_counter() - t0
        if self.best <= self.target or self.fit_seconds() >= self.max_seconds:
            raise Stop()

    def fit_seconds(self):
        return time.perf_counter() - self.start - self.probe_time

    def _update_no_improvement_count(self, early_stopping, X, y, sample_weight):
        self._probe()
        self._no_improvement_count = 0

    def _loss_grad_lbfgs(self, packed, *args):
        out = super()._loss_grad_lbfgs(packed, *args)  # unpacks `packed` into coefs_ first
        self._probe()
        return out


def load(path):
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    return data[:, :6], data[:, 6:]


def main():
    outdir, target = sys.argv[1], float(sys.argv[2])
    max_seconds = float(sys.argv[3]) if len(sys.argv) > 3 else 120.0
    solvers = (sys.argv[4] if len(sys.argv) > 4 else "lbfgs,adam:64:0.003,adam:64:0.01,adam:64:0.03,adam:200:0.001")
    dtypes = (sys.argv[5] if len(sys.argv) > 5 else "float64,float32").split(",")
    xtr, ytr = load(f"{outdir}/train.csv")
    xte, yte = load(f"{outdir}/test.csv")
    lo, hi = xtr.min(axis=0), xtr.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    xtr, xte = (xtr - lo) / span, (xte - lo) / span
    warnings.filterwarnings("ignore", category=ConvergenceWarning)
    common = dict(hidden_layer_sizes=(25, 25), activation="logistic", random_state=1, tol=0.0,
                  max_iter=10**9, alpha=0.0)
    for dtype, spec in ((d, s) for s in solvers.split(",") for d in dtypes):
        parts = spec.split(":")
        if parts[0] == "adam" and len(parts) == 3:
            net = Probe(solver="adam", batch_size=int(parts[1]), learning_rate_init=float(parts[2]),
                        n_iter_no_change=10**9, shuffle=True, **common)
            name = f"adam (bs {parts[1]}, lr {parts[2]})"
        elif parts[0] == "lbfgs":
            net = Probe(solver="lbfgs", max_fun=10**9, **common)
            name = "lbfgs"
        else:
            raise SystemExit(f"unknown solver {spec!r} (lbfgs or adam:BATCH:LR)")
        name = f"{name} {dtype}"
        net.setup(xte.astype(dtype), yte.astype(dtype), target, max_seconds)
        try:
            net.fit(xtr.astype(dtype), ytr.astype(dtype))
        except Stop:
            pass
        seconds = net.fit_seconds()
        print(json.dumps({"impl": "sklearn", "optimizer": name, "seconds": round(seconds, 3),
                          "epochs": net.evals, "best_test_rmse": round(net.best, 6),
                          "reached": net.best <= target}))
        sys.stdout.flush()


if __name__ == "__main__":
    main()

#!/usr/bin/env bash
# Training-speed benchmark, softgrasp vs scikit-learn (issue 3): both train the 6-25-25-4 sigmoid
# inverse-model net on the same 10,000-sample synthetic data set (same 80/20 split) to the same test RMSE,
# over the same grid of Adam settings (scikit-learn in float64 and float32), ROUNDS times in alternation;
# the table shows each setting's median time to that target, and the ratio is scikit-learn's best median
# over softgrasp's best median.
#   usage: bench/run_train_bench.sh [TARGET_RMSE_RAD=0.02] [MAX_SECONDS=30] [N=10000] [ROUNDS=3] [OURS] [SKLEARN]
# OURS / SKLEARN: comma-separated optimiser lists (default: the grid below for both); `adam:BATCH:LR` picks
# Adam's minibatch and learning rate, `lbfgs` adds full-batch L-BFGS (slow: tens of seconds per fit, so not
# in the default grid). Each sklearn solver is one uninterrupted fit (see bench/sklearn_compare.py).
# Creates the venv .venv-bench (git-ignored) with scikit-learn on first use.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
target="${1:-0.02}"
max_seconds="${2:-30}"
n="${3:-10000}"
rounds="${4:-3}"
grid=""
for bs in 16 32 64 128; do
  for lr in 0.01 0.03 0.05 0.1; do
    grid="$grid${grid:+,}adam:$bs:$lr"
  done
done
ours="${5:-$grid}"
theirs="${6:-$grid}"
venv="$root/.venv-bench"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet scikit-learn
fi
data="$(mktemp -d)"
trap 'rm -rf "$data"' EXIT
cd "$root"
cargo build --quiet --release -p softgrasp-engine --example export_bench_data --example train_to_target
cargo run --quiet --release -p softgrasp-engine --example export_bench_data -- "$data" "$n" 1 >/dev/null
echo "data: $n samples (80/20), target test RMSE $target rad, at most $max_seconds s each, $rounds rounds;" \
  "$(nproc) cores; load $(cut -d' ' -f1-3 /proc/loadavg); commit $(git rev-parse --short HEAD 2>/dev/null || echo '?')"
results="$data/results.jsonl"
for round in $(seq "$rounds"); do
  cargo run --quiet --release -p softgrasp-engine --example train_to_target -- "$data" "$target" "$max_seconds" "$ours" >>"$results"
  "$venv/bin/python" "$root/bench/sklearn_compare.py" "$data" "$target" "$max_seconds" "$theirs" >>"$results"
done
"$venv/bin/python" - "$results" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
runs = {}
for r in rows:
    runs.setdefault((r["impl"], r["optimizer"]), []).append(r)
table = []
for (impl, opt), rs in runs.items():
    reached = all(r["reached"] for r in rs)
    table.append(dict(impl=impl, optimizer=opt, reached=reached,
                      seconds=statistics.median(r["seconds"] for r in rs),
                      spread=(min(r["seconds"] for r in rs), max(r["seconds"] for r in rs)),
                      epochs=statistics.median(r["epochs"] for r in rs),
                      best=min(r["best_test_rmse"] for r in rs), n=len(rs)))
def best(impl):
    done = [t for t in table if t["impl"] == impl and t["reached"]]
    return min(done, key=lambda t: t["seconds"]) if done else None
ours, theirs = best("softgrasp"), best("sklearn")
print(f"{'implementation':<12} {'optimiser':<30} {'reached':<7} {'median s':>9} {'min-max s':>13} {'epochs':>7} {'best RMSE':>10} {'x ours best':>12}")
for t in sorted(table, key=lambda t: (t["impl"] != "softgrasp", t["seconds"])):
    ratio = f"{t['seconds'] / ours['seconds']:.1f}x" if ours and t["reached"] else "not reached"
    lo, hi = t["spread"]
    print(f"{t['impl']:<12} {t['optimizer']:<30} {str(t['reached']):<7} {t['seconds']:>9.3f} {lo:>6.2f}-{hi:<6.2f} {t['epochs']:>7g} {t['best']:>10.6f} {ratio:>12}")
if ours and theirs:
    print(f"softgrasp best: {ours['optimizer']}, median {ours['seconds']:.3f} s; scikit-learn best: "
          f"{theirs['optimizer']}, median {theirs['seconds']:.3f} s: softgrasp {theirs['seconds'] / ours['seconds']:.1f}x faster")
else:
    print("one side did not reach the target: no ratio")
PY

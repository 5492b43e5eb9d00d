#!/usr/bin/env bash
# Training-speed benchmark, softgrasp vs scikit-learn (issue 3): both train the 6-25-25-4 sigmoid
# inverse-model net on the same 10,000-sample synthetic data set (same 80/20 split) to the same test RMSE,
# and the table shows each one's time to that target and the ratio to softgrasp's best.
#   usage: bench/run_train_bench.sh [TARGET_RMSE_RAD=0.01] [MAX_SECONDS=120] [N=10000] [OURS] [SKLEARN]
# OURS / SKLEARN: comma-separated optimiser lists (defaults below); `adam:BATCH:LR` picks Adam's minibatch
# and learning rate. Each sklearn solver is one uninterrupted fit (see bench/sklearn_compare.py).
# Creates the venv /work/main/.venv-bench (git-ignored) with scikit-learn on first use.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
target="${1:-0.01}"
max_seconds="${2:-120}"
n="${3:-10000}"
ours="${4:-adam:64:0.003,adam:64:0.01,adam:64:0.03,lbfgs}"
theirs="${5:-adam:64:0.003,adam:64:0.01,adam:64:0.03,adam:200:0.001,lbfgs}"
venv="$root/.venv-bench"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet scikit-learn
fi
data="$(mktemp -d)"
trap 'rm -rf "$data"' EXIT
cd "$root"
cargo run --quiet --release -p softgrasp-engine --example export_bench_data -- "$data" "$n" 1 >/dev/null
echo "data: $n samples (80/20), target test RMSE $target rad, at most $max_seconds s each; $(nproc) cores; load $(cut -d' ' -f1-3 /proc/loadavg)"
results="$data/results.jsonl"
cargo run --quiet --release -p softgrasp-engine --example train_to_target -- "$data" "$target" "$max_seconds" "$ours" | tee -a "$results" >/dev/null
"$venv/bin/python" "$root/bench/sklearn_compare.py" "$data" "$target" "$max_seconds" "$theirs" | tee -a "$results" >/dev/null
"$venv/bin/python" - "$results" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
ours = [r for r in rows if r["impl"] == "softgrasp" and r["reached"]]
best = min((r["seconds"] for r in ours), default=None)
theirs = [r for r in rows if r["impl"] == "sklearn" and r["reached"]]
print(f"{'implementation':<12} {'optimiser':<24} {'reached':<7} {'seconds':>9} {'epochs':>8} {'best test RMSE':>15} {'x softgrasp best':>17}")
for r in rows:
    ratio = f"{r['seconds'] / best:.1f}x" if best and r["reached"] else ("not reached" if not r["reached"] else "-")
    print(f"{r['impl']:<12} {r['optimizer']:<24} {str(r['reached']):<7} {r['seconds']:>9.2f} {r['epochs']:>8} {r['best_test_rmse']:>15.6f} {ratio:>17}")
if best and theirs:
    fastest = min(r["seconds"] for r in theirs)
    print(f"softgrasp best {best:.2f} s, scikit-learn best {fastest:.2f} s: softgrasp {fastest / best:.1f}x faster")
else:
    print("one side did not reach the target: no ratio")
PY

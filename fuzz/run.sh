#!/usr/bin/env bash
# Build every fuzz target once, then run them one after another, each for SECONDS (default 600) in one
# process (one job: -jobs=1 without its fork-mode log files), and print libFuzzer's closing figures.
# Usage (from anywhere): fuzz/run.sh [SECONDS] [TARGET ...]; SKIP_BUILD=1 runs the binaries as built;
# FUZZ_FLAGS adds libFuzzer flags (none needed since the fixes in docs/FUZZING.md; the last round needed
# -malloc_limit_mb=8192 for session_file).
# The binaries run directly rather than through `cargo fuzz run`, so edits others make to the tree
# mid-run do not rebuild (and delay) the later targets. The corpus of TARGET grows in
# fuzz/corpus/TARGET (not committed); fuzz/seeds/TARGET seeds it; crashes land in fuzz/artifacts/TARGET.
set -u
cd "$(dirname "$0")"
secs=${1:-600}
shift || true
targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=(qi_message qi_value tactile_frames session_file command_line config_toml camera_files)
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-target-fuzz}
if [ "${SKIP_BUILD:-0}" != 1 ]; then
  echo "build from $(date -u +%H:%M:%S) at HEAD $(git rev-parse --short HEAD)" \
    "($(git status --porcelain --untracked-files=no | wc -l) files with uncommitted edits)"
  cargo +nightly fuzz build -O || exit 1
  echo "built at $(date -u +%H:%M:%S)"
fi
bin="$CARGO_TARGET_DIR/x86_64-unknown-linux-gnu/release"
mkdir -p logs
for t in "${targets[@]}"; do
  mkdir -p "corpus/$t" "artifacts/$t"
  log="logs/$t.log"
  # Which code the run is on: the binary's build time and the commit (plus uncommitted edits) then.
  echo "== $t for ${secs}s (log fuzz/$log) from $(date -u +%H:%M:%S); binary built $(date -u -r "$bin/$t" +%H:%M:%S)," \
    "HEAD $(git rev-parse --short HEAD)"
  "$bin/$t" -artifact_prefix="artifacts/$t/" -max_total_time="$secs" -rss_limit_mb=2048 -timeout=10 \
    -print_final_stats=1 ${FUZZ_FLAGS:-} "corpus/$t" "seeds/$t" >"$log" 2>&1
  rc=$?
  echo "   exit $rc; corpus files: $(find "corpus/$t" -type f | wc -l), $(du -sh "corpus/$t" | cut -f1)"
  grep -E "(DONE|INITED) +cov|^Done [0-9]+ runs|stat::number_of_executed_units|panicked|ERROR: libFuzzer|SUMMARY" "$log" | tail -6
done

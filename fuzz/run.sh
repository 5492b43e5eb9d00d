#!/usr/bin/env bash
# Run fuzz targets one after another, each for SECONDS (default 600) in one process (one job, as -jobs=1 but without its fork-mode log files), and print
# libFuzzer's closing figures. Usage (from the repo root): fuzz/run.sh [SECONDS] [TARGET ...]
# The corpus of TARGET grows in fuzz/corpus/TARGET (not committed); fuzz/seeds/TARGET seeds it.
set -u
cd "$(dirname "$0")"
secs=${1:-600}
shift || true
targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=(qi_message qi_value tactile_frames session_file command_line config_toml camera_files)
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-/work/target-fuzz}
mkdir -p logs
for t in "${targets[@]}"; do
  mkdir -p "corpus/$t"
  log="logs/$t.log"
  echo "== $t for ${secs}s (log fuzz/$log)"
  cargo +nightly fuzz run -O "$t" "corpus/$t" "seeds/$t" -- \
    -max_total_time="$secs" -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 >"$log" 2>&1
  rc=$?
  echo "   exit $rc; corpus files: $(find "corpus/$t" -type f | wc -l), $(du -sh "corpus/$t" | cut -f1)"
  grep -E "^#[0-9]+ *(DONE|INITED)|^Done [0-9]+ runs|stat::number_of_executed_units|panicked|ERROR: libFuzzer|SUMMARY" "$log" | tail -6
done

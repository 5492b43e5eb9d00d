#!/usr/bin/env bash
# Regenerate the example sessions in sessions/ on the embedded simulator with fixed seeds:
#   sessions/babble-train/  motor babbling + training, recorded (sessions/scripts/babble-train.txt): a small
#                           data set so the recording stays small; its models are for replay, not for use
#   sessions/grasp/         the reach -> servo -> grasp task, recorded, with models trained off the record
#                           on 3,000 IK samples first (kept in sessions/grasp/models and data/)
# Usage: scripts/make-example-sessions.sh   (set CARGO_TARGET_DIR to reuse a build)
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p softgrasp
bin="${CARGO_TARGET_DIR:-target}/release/softgrasp"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
rm -rf sessions/babble-train sessions/grasp
"$bin" --seed 3 --sessions-dir sessions --record babble-train run sessions/scripts/babble-train.txt >/dev/null
"$bin" eval reach --trials 1 --seed 3 --ik-samples 3000 --modulation-actions 200 --save "$work/models" >/dev/null
"$bin" --seed 3 --sessions-dir sessions --record grasp grasp --session "$work/models" >/dev/null
"$bin" --sessions-dir sessions sessions list
du -sh sessions/babble-train sessions/grasp

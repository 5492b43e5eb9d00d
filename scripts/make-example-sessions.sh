#!/usr/bin/env bash
# Regenerate the example sessions in sessions/ from the headless scripts in sessions/scripts/, on the
# embedded simulator with fixed seeds:
#   sessions/babble-train/  motor babbling + training (session.mcap, models/, data/)
#   sessions/grasp/         the reach -> servo -> grasp task with babble-train's models
# Usage: scripts/make-example-sessions.sh   (set CARGO_TARGET_DIR to reuse a build)
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p softgrasp
bin="${CARGO_TARGET_DIR:-target}/release/softgrasp"
rm -rf sessions/babble-train sessions/grasp
"$bin" --seed 3 --sessions-dir sessions --record babble-train run sessions/scripts/babble-train.txt
"$bin" --seed 3 --sessions-dir sessions --record grasp grasp --session sessions/babble-train
"$bin" --sessions-dir sessions sessions list
du -sh sessions/babble-train sessions/grasp

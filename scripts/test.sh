#!/usr/bin/env bash
# Run every test of the workspace: unit tests, end-to-end tests of the binary (headless scripts, the TUI
# in a pseudo-terminal), and the tests against real peers (libqi, pseudo-terminals, OpenCV, mcap reader).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-deps.sh
export SOFTGRASP_PYTHON="$PWD/.venv/bin/python"
cargo test --workspace --all-targets --no-fail-fast "$@"

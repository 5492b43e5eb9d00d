#!/usr/bin/env bash
# Install what softgrasp needs on Debian 12 and is not there yet: system libraries (OpenCV 4.6 with the
# contrib ArUco module, clang for the opencv bindings, socat and tmux for the tests) and a Python venv at
# .venv with the real peers the tests talk to (libqi's `qi`, the independent `mcap` reader, OpenCV's
# Python bindings for the reference detector). Safe to run again: it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

# g++, arduino-core-avr, arduino-builder and universal-ctags: the tactile board firmware is built for the
# host and for an ATmega328P in drivers/tactile/tests/firmware.rs (drivers/firmware/build-avr.sh).
# procps: the tests use pgrep and /usr/bin/kill (a minimal Debian image may lack them).
# python3-opencv: bench/camera_compare.py times Debian's OpenCV 4.6 Python bindings (the OpenCV the Rust code
# links) beside the pip wheel.
APT_PACKAGES=(libopencv-dev libopencv-contrib-dev clang libclang-dev pkg-config socat tmux python3-venv
  g++ arduino-core-avr arduino-builder universal-ctags procps python3-opencv)
# mcap-protobuf-support, foxglove-schemas-protobuf and websockets: the independent Foxglove checks
# (tests/foxglove_check.py decodes the protobuf channels, tests/foxglove_ws_client.py speaks the protocol).
PIP_PACKAGES=(qi==3.1.5 mcap "opencv-contrib-python-headless>=4.7,<5" numpy mcap-protobuf-support
  foxglove-schemas-protobuf websockets)

missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "install-deps: apt packages: ${missing[*]}"
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

if ! command -v cargo >/dev/null 2>&1; then
  echo "install-deps: no Rust toolchain (cargo) on PATH: install Rust 1.88 or newer with rustup first" >&2
  exit 1
fi
# CI runs `cargo fmt --check` and `cargo clippy`: a minimal rustup profile has neither.
if ! cargo fmt --version >/dev/null 2>&1 || ! cargo clippy --version >/dev/null 2>&1; then
  if command -v rustup >/dev/null 2>&1; then
    echo "install-deps: rustup components rustfmt clippy"
    rustup component add rustfmt clippy
  else
    echo "install-deps: cargo fmt or cargo clippy missing and no rustup to add them" >&2
    exit 1
  fi
fi

# The venv is built with CPython 3.11 when there is one (Debian 12's python3 is 3.11; the `qi` wheel
# pinned below is built for a matching CPython, and the venv used so far is 3.11). PYTHON overrides.
if [ -z "${PYTHON:-}" ] && command -v python3.11 >/dev/null 2>&1; then
  PY=python3.11
else
  PY=${PYTHON:-python3}
fi
if [ ! -x .venv/bin/python ]; then
  echo "install-deps: creating .venv"
  "$PY" -m venv .venv
fi
need_pip=0
for p in "${PIP_PACKAGES[@]}"; do
  name=${p%%[=<>]*}
  .venv/bin/pip show -q "$name" >/dev/null 2>&1 || need_pip=1
done
if [ $need_pip -eq 1 ]; then
  echo "install-deps: pip packages into .venv: ${PIP_PACKAGES[*]}"
  .venv/bin/pip install -q --disable-pip-version-check "${PIP_PACKAGES[@]}"
fi

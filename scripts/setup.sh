#!/usr/bin/env bash
# One-time set-up on a fresh Debian machine (called by `make`): system packages for headless
# MuJoCo (Mesa EGL) and Open3D (libusb), then .venv with the project and its dev extra.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3

apt_pkgs=(libegl-mesa0 libgl1-mesa-dri libegl1 libusb-1.0-0 libgomp1)
missing=()
for p in "${apt_pkgs[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing system packages: ${missing[*]}"
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $PY"
  "$PY" -m venv .venv
  .venv/bin/pip install -q --upgrade pip
fi
# torch is pinned (==2.13.0) in pyproject.toml so pip takes the CPU build, not a CUDA one.
.venv/bin/pip install -q -e '.[dev]'
.venv/bin/dvc config --local core.analytics false >/dev/null 2>&1 || true
touch .venv/.installed

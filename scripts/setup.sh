#!/usr/bin/env bash
# One-time set-up on a fresh Debian machine (called by `make`): system packages for headless
# MuJoCo (Mesa EGL) and Open3D (libusb), then .venv with exactly the versions in
# requirements.lock (every transitive dependency, hash-checked), then the project itself.
# The lock is regenerated only on purpose, by `make lock`; pyproject.toml keeps the ranges.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
LOCK=requirements.lock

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
fi
# Exactly the lock: --require-hashes refuses any file whose hash differs, --no-deps refuses any
# package the lock does not name.  torch is the CPU build 2.13.0+cpu (find-links on this kind of
# machine; elsewhere: --extra-index-url https://download.pytorch.org/whl/cpu).  pip-sync
# semantics: packages that are installed but no longer locked are removed afterwards.
echo "setup: installing $LOCK into .venv"
if ! .venv/bin/python -m pip install -q --require-hashes --no-deps -r "$LOCK"; then
  echo "setup: pip could not install $LOCK (see above). If a file's hash differs, the registry" >&2
  echo "  serves a different build than the one locked: run 'make lock' on purpose and commit it." >&2
  exit 1
fi
locks=("$LOCK")
# the optional Contact-GraspNet stack stays when it was installed (scripts/setup_cgn.sh)
[ -f .venv/.installed-cgn ] && locks+=(requirements-cgn.lock)
extra=$(.venv/bin/python -m pipeline.lockfile extras "${locks[@]}")
if [ -n "$extra" ]; then
  echo "setup: removing packages not in ${locks[*]}: $extra"
  # shellcheck disable=SC2086
  .venv/bin/python -m pip uninstall -q -y $extra
fi
# the project itself, editable, built with the locked setuptools (no fresh resolution)
PYTHONWARNINGS=ignore .venv/bin/python -m pip install -q --no-deps --no-build-isolation -e .
.venv/bin/dvc config --local core.analytics false >/dev/null 2>&1 || true
touch .venv/.installed

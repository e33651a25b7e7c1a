#!/usr/bin/env bash
# The optional Contact-GraspNet stack (called by `make setup-cgn` and `make test`), on top of the
# .venv that scripts/setup.sh built: exactly requirements-cgn.lock, hash-checked, no resolution.
# torch-cluster has no wheel on PyPI: pip compiles its C++ extensions against the installed torch
# (--no-build-isolation).  Its setup.py turns ninja off, so the parallelism is setuptools' own
# (build_ext --parallel, one extension per core, through DIST_EXTRA_CONFIG).  A compiler and
# Python's headers are installed from Debian when missing.  See docs/contact_graspnet.md.
set -euo pipefail
cd "$(dirname "$0")/.."
LOCK=requirements-cgn.lock
PY=.venv/bin/python
[ -x "$PY" ] || { echo "setup-cgn: no .venv: run 'make setup' first" >&2; exit 1; }

pyver=$($PY -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')
include=$($PY -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
missing=()
command -v c++ >/dev/null 2>&1 || missing+=(g++)
[ -f "$include/Python.h" ] || missing+=("python$pyver-dev")
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup-cgn: installing build tools for torch-cluster: ${missing[*]}"
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  if ! { $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null; }; then
    echo "setup-cgn: could not install ${missing[*]} with apt-get: torch-cluster (Contact-GraspNet's" >&2
    echo "  fps/radius/knn) compiles from source and needs a C++ compiler and Python $pyver's headers;" >&2
    echo "  install them (Debian/Ubuntu: apt-get install g++ python$pyver-dev) and rerun 'make setup-cgn'" >&2
    exit 1
  fi
fi

if $PY -m pipeline.lockfile check requirements.lock "$LOCK" >/dev/null 2>&1; then
  echo "setup-cgn: .venv already matches requirements.lock + $LOCK"
  touch .venv/.installed-cgn
  exit 0
fi
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
printf '[build_ext]\nparallel = %s\n' "${MAX_JOBS:-$(nproc)}" >"$tmp/setup.cfg"
echo "setup-cgn: installing $LOCK into .venv (torch-cluster compiles from source: ~6 min on 2 cores)"
start=$(date +%s)
if ! DIST_EXTRA_CONFIG="$tmp/setup.cfg" \
    $PY -m pip install -q --require-hashes --no-deps --no-build-isolation -r "$LOCK"; then
  echo "setup-cgn: pip could not install $LOCK (see above). torch-cluster builds from source:" >&2
  echo "  it needs a C++ compiler (g++), Python's headers and the locked torch in .venv." >&2
  exit 1
fi
echo "setup-cgn: done in $(( $(date +%s) - start )) s"
PYTHONWARNINGS=ignore $PY -c "import pipeline.grasps.contact_graspnet as c; c.load_model()" \
  || { echo "setup-cgn: cgn_pytorch installed but its model does not load (see above)" >&2; exit 1; }
touch .venv/.installed-cgn

#!/usr/bin/env bash
# Create .venv (if missing) with a Python >= 3.12, install the pinned requirements
# and the package.  Idempotent: a second run only re-checks the install.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}

find_python() {
  local candidates=(python3.13 python3.12 python3)
  if command -v pyenv >/dev/null 2>&1; then
    for d in "$(pyenv root)"/versions/3.1[2-9]*; do candidates+=("$d/bin/python"); done
  fi
  for d in /usr/bin /usr/local/bin "$HOME"/.pyenv/versions/3.1[2-9]*/bin; do
    candidates+=("$d/python3.13" "$d/python3.12" "$d/python")
  done
  for py in "${candidates[@]}"; do
    if command -v "$py" >/dev/null 2>&1 && \
       "$py" -c 'import sys, venv; sys.exit(0 if sys.version_info >= (3, 12) else 1)' >/dev/null 2>&1; then
      command -v "$py"; return 0
    fi
  done
  return 1
}

if [ ! -x "$VENV/bin/python" ]; then
  PY=$(find_python) || { echo "setup: no Python >= 3.12 with venv found" >&2; exit 1; }
  echo "setup: creating $VENV with $PY ($("$PY" --version))"
  "$PY" -m venv "$VENV"
fi
if ! "$VENV/bin/python" -c 'import fenicsfiber, dolfinx, gmsh, numba, pyvista' >/dev/null 2>&1 || \
   [ requirements.lock -nt "$VENV/.installed" ] || [ pyproject.toml -nt "$VENV/.installed" ]; then
  "$VENV/bin/python" -m pip install -q --upgrade "pip>=24"
  "$VENV/bin/python" -m pip install -q -r requirements.lock
  "$VENV/bin/python" -m pip install -q --no-build-isolation --no-deps -e .
  touch "$VENV/.installed"
fi
echo "setup: $("$VENV/bin/python" -c 'import mpi4py.MPI, dolfinx; print("dolfinx", dolfinx.__version__)') ready in $VENV"

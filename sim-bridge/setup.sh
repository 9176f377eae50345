#!/usr/bin/env bash
# Creates sim-bridge/.venv with the simulator's pinned requirements (MuJoCo, NumPy), for users
# who want only the simulator. The project's own tests use the shared .venv (scripts/setup-venv),
# which installs the same requirements.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
python=${PYTHON:-python3}
if ! "$python" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)'; then
  echo "error: sim-bridge needs Python >= 3.11 (found $("$python" --version 2>&1)); set PYTHON" >&2
  exit 2
fi
"$python" -m venv "$here/.venv"
"$here/.venv/bin/pip" install --disable-pip-version-check -q -r "$here/requirements.txt"
echo "sim-bridge venv ready: $here/.venv/bin/python -m a1sim --help (run from $here)"

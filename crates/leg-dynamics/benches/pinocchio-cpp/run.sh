#!/usr/bin/env bash
# Builds and runs the Pinocchio C++ benchmark of the A1 leg (header-only, from the pin wheel's
# headers and cmeel-eigen in the project venv). A benchmark, not a test: never run in CI.
# Usage: crates/leg-dynamics/benches/pinocchio-cpp/run.sh   (A1_VENV overrides <root>/.venv)
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../../../.." && pwd)
venv=${A1_VENV:-$root/.venv}
if [ ! -x "$venv/bin/python" ]; then
  echo "error: no venv at $venv (run scripts/setup-venv)" >&2
  exit 2
fi
site=$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
inc="$site/cmeel.prefix/include"
if [ ! -d "$inc/eigen3" ]; then
  echo "error: Eigen headers missing under $inc (install cmeel-eigen into the venv)" >&2
  exit 2
fi
out=${TMPDIR:-/tmp}/a1-pinocchio-bench
mkdir -p "$out"
echo "compiling (about two minutes)..." >&2
# Header-only (no template instantiation library); the Boost limits Pinocchio needs.
g++ -O3 -march=native -DNDEBUG -std=c++17 -w \
  -DBOOST_MPL_LIMIT_LIST_SIZE=30 -DBOOST_MPL_LIMIT_VECTOR_SIZE=30 \
  -DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS -DBOOST_FUSION_INVOKE_MAX_ARITY=12 -I"$inc" -I"$inc/eigen3" \
  "$here/main.cpp" -o "$out/pinocchio-bench"
"$out/pinocchio-bench"

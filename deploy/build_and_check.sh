#!/usr/bin/env bash
# Build the C++ check against the torch wheel's libtorch and run it on an exported policy.
#
#   deploy/build_and_check.sh [EXPORT_DIR]      (run from anywhere; default EXPORT_DIR: a demo export)
#
# Without EXPORT_DIR, a demo policy (random widened weights) is written and exported to
# $BUILD_DIR/demo_export first. Environment: PYTHON (default: the repo's .venv/bin/python),
# BUILD_DIR (default: build/deploy), JOBS (default: 2), BENCH (latency runs, default 5000).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PYTHON="${PYTHON:-$ROOT/.venv/bin/python}"
BUILD_DIR="${BUILD_DIR:-$ROOT/build/deploy}"
JOBS="${JOBS:-2}"
BENCH="${BENCH:-5000}"

TORCH_PREFIX="$("$PYTHON" -c 'import torch, torch.utils; print(torch.utils.cmake_prefix_path)')"
GENERATOR=()
if command -v ninja >/dev/null 2>&1; then GENERATOR=(-G Ninja); fi

mkdir -p "$BUILD_DIR"
t0=$(date +%s)
cmake -S "$ROOT/deploy" -B "$BUILD_DIR" "${GENERATOR[@]}" -DCMAKE_BUILD_TYPE=Release \
      -DCMAKE_PREFIX_PATH="$TORCH_PREFIX" >"$BUILD_DIR.configure.log" 2>&1 \
  || { cat "$BUILD_DIR.configure.log" >&2; exit 1; }
cmake --build "$BUILD_DIR" -j "$JOBS" >"$BUILD_DIR.build.log" 2>&1 \
  || { cat "$BUILD_DIR.build.log" >&2; exit 1; }
echo "built $BUILD_DIR/aster_policy_check in $(( $(date +%s) - t0 )) s" >&2

EXPORT_DIR="${1:-}"
if [[ -z "$EXPORT_DIR" ]]; then
  EXPORT_DIR="$BUILD_DIR/demo_export"
  rm -rf "$BUILD_DIR/demo_policy"
  JAX_PLATFORMS=cpu "$PYTHON" -m aster_jax.cli export "$BUILD_DIR/demo_policy" --out "$EXPORT_DIR" \
    --write-demo-policy >&2
fi
exec "$BUILD_DIR/aster_policy_check" "$EXPORT_DIR/policy.ts" "$EXPORT_DIR/check_observations.f32" \
     "$EXPORT_DIR/check_actions.f32" --bench "$BENCH"

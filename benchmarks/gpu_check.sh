#!/usr/bin/env bash
# One prepared GPU check (issue 36), meant for a single device call of under 10 minutes:
#   1. install (skipped with NO_INSTALL=1: the environment already has aster-jax and CUDA JAX),
#   2. the test suite's fast subset on the default backend (the GPU),
#   3. training throughput, cold compile time and peak memory at 2,048 / 8,192 / 32,768 envs,
#   4. the default preset trained for a fixed budget (BUDGET env-steps, default 1e8), validated.
# Everything goes under OUT (default ./gpu_check). TINY=1: the same steps, sized for a CPU
# (64/128 envs, a 2e5-step budget), to check the script itself before spending device time.
#   bash benchmarks/gpu_check.sh                    # on the GPU machine
#   TINY=1 NO_INSTALL=1 bash benchmarks/gpu_check.sh  # here, a dry run on the CPU
set -u -o pipefail
cd "$(dirname "$0")/.."
OUT=$(mkdir -p "${OUT:-gpu_check}" && cd "${OUT:-gpu_check}" && pwd)   # absolute from here on
log() { echo "[$(date +%H:%M:%S)] $*" | tee -a "$OUT/steps.log"; }
PY=${PY:-python3}
if [ "${NO_INSTALL:-0}" != 1 ]; then
  log "install"
  $PY -m venv .venv-gpu && PY=.venv-gpu/bin/python
  $PY -m pip install -q -e '.[cuda,dev]' -c constraints.txt -c constraints-cuda.txt 2>&1 | tail -3 | tee -a "$OUT/steps.log"
elif [ -x .venv/bin/python ]; then
  PY=${PY_OVERRIDE:-.venv/bin/python}
fi
export PYTHONUNBUFFERED=1 ASTER_JAX_CACHE="$OUT/xla_cache"
$PY -c "import jax; print('devices:', jax.devices())" 2>&1 | tee -a "$OUT/steps.log"
if [ "${TINY:-0}" = 1 ]; then
  SIZES="64 128"; SIZE_ARGS="--unroll 8 --minibatches 4 --epochs 2 --iters-per-call 2 --calls 1"
  BUDGET=${BUDGET:-200000}; TRAIN_SET="--preset smoke --set ppo.total_env_steps=$BUDGET --set validation.tracks=4"
  TESTS="tests/test_dynamics.py -k energy"
else
  SIZES="2048 8192 32768"; SIZE_ARGS=""
  BUDGET=${BUDGET:-100000000}; TRAIN_SET="--preset default --set ppo.total_env_steps=$BUDGET --set validation.tracks=200"
  TESTS="tests/test_dynamics.py tests/test_env.py tests/test_hdss.py tests/test_ppo.py"
fi
log "tests on the default backend: $TESTS"
$PY -m pytest -q -x -p no:cacheprovider $TESTS 2>&1 | tail -5 | tee "$OUT/tests.txt" | tee -a "$OUT/steps.log"
log "throughput at $SIZES envs"
$PY benchmarks/gpu_check.py --num-envs $SIZES $SIZE_ARGS --out "$OUT/throughput.json" 2>&1 | tee -a "$OUT/steps.log"
log "train $BUDGET env-steps"
$PY -m aster_jax.cli train $TRAIN_SET --set validation.every=50 --out "$OUT/run" --no-progress \
  > "$OUT/train.txt" 2> "$OUT/train.err"
tail -12 "$OUT/train.txt" | tee -a "$OUT/steps.log"
rm -rf "$OUT/run/checkpoints" "$OUT/xla_cache"   # keep what comes back small: config, metrics, policy
log "done"

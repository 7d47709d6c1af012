#!/usr/bin/env bash
# Score screening runs of issue 35 by the 1000-track protocol (results/screening.md):
#   bash experiments/inverted/score.sh RUN [RUN ...]
# For each RUN (a run directory with policy/): aster-jax eval on the 1000 validation tracks
# (--track random --seed 2) into RUN/eval, then where its tracks end (track_ends.py) and what
# follows its inverted gates (after_inverted.py); the printed reports go to RUN/eval/*.txt.
set -euo pipefail
py=.venv/bin/python
here=$(dirname "$0")
for run in "$@"; do
  name=$(basename "$run")
  echo "== $name $(date -u +%H:%M:%S)"
  .venv/bin/aster-jax eval "$run" --track random --seed 2 --num-tracks 1000 --no-figure --out "$run/eval" \
    > "$run/eval.log" 2>&1 || { tail -5 "$run/eval.log"; exit 1; }
  tail -3 "$run/eval.log"
  $py "$here/track_ends.py" "$run/eval/metrics.csv" | tee "$run/eval/track_ends.txt"
  $py "$here/after_inverted.py" "$name=$run/eval/metrics.csv" | tee "$run/eval/after_inverted.txt"
done

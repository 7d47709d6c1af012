#!/usr/bin/env bash
# The shipped policy on the 1000 validation tracks (seed 2) drawn with another share of
# inverted waypoints (the protocol's is 0.3, this project's choice: the paper gives none).
# A copy of results/policy whose config.json has env.p_inverted = P, flown with
# --run-sampler (the run's own sampler; the rest of it is the protocol's). Run from the
# repository root; writes /tmp/inverted_share/.
set -eu
out=/tmp/inverted_share
for p in 0.0 0.1 0.2 0.3; do
  d=$out/p$p; rm -rf "$d"; mkdir -p "$d"; cp -r results/policy/policy "$d/"
  .venv/bin/python - "$p" "$d" <<'PY'
import json, sys
c = json.load(open("results/policy/config.json")); c["env"]["p_inverted"] = float(sys.argv[1])
json.dump(c, open(sys.argv[2] + "/config.json", "w"), indent=1)
PY
  echo -n "p_inverted $p: "
  .venv/bin/aster-jax eval "$d" --run-sampler --track random --seed 2 --num-tracks 1000 --no-figure \
    --out "$out/ev_p$p" 2>&1 | grep "^random ("
done

#!/usr/bin/env bash
# The recipe of the shipped policy R1t15 (results/policy/TRAINING.md, "How it was trained"):
#   S2: PPO from scratch, heading-frame observation, big batch, 2 s stall limit (3.9e7 env-steps);
#   E3: a closed-loop expert for the inverted gates, trained by gradient through the dynamics
#       from S2's weights (`aster-jax expert`, 2000 iterations);
#   P3: PPO from S2's weights with an in-program DAgger term toward E3 on inverted flight
#       (ppo.expert_coef 2, 4e7 env-steps);
#   E7, P9 and E8, P10: two rounds of an expert that also flies on toward the gate after the
#       inverted one (`aster-jax expert --w-next 0.05 --keep best`, from P3, then from P9) and
#       1.3e7 env-steps of PPO toward it (from P3, then from P9);
#   P15: P10 continued for 1.3e7 env-steps toward E8 with the discount gamma 0.99 instead of
#       the preset's 0.995 (the thirteenth session's, shipped then);
#   P23, P24, P25, P26: plain PPO again (no expert term, ppo.expert_coef 0) at gamma 0.99,
#       each stage from the one before: 1.3e7, 2.6e7, 3.9e7 and 3.9e7 env-steps (the
#       fourteenth session's, which shipped P26);
#   P28, P29: the same for 3.9e7 env-steps each, with the adaptive learning rate's KL target
#       (ppo.desired_kl) lowered from 0.01 to 0.005, then 0.0025 (the fifteenth session's; a
#       second training seed showed afterwards that the lower target is not what helped);
#   P33 ... P38: six more such stages of 3.9e7 env-steps with the crash penalty tripled
#       (env.r_bound 30, the paper's 10), P34-P38 also with a progress reward
#       (env.shaping_progress 3 per metre closed toward the gate; the sixteenth session's);
#       (P37 crashes on the double loops, P38 completes them; P38 was shipped then);
#   P39, P40: two more such stages (P40: 3.9e7 env-steps rounded to 298 iterations, as are
#       P41e, P42);
#   P41e: P40 continued without the entropy bonus (ppo.entropy_coef 0, the recipe's 1e-3);
#   P42: P41e continued so, with the crash penalty 5x (env.r_bound 50; the seventeenth
#       session's, shipped then);
#   Q2h, Q3h, Q4h, Q5h, Q6hs, Q7hs, Q8hs: seven more such stages with the quadrotor's height
#       above the floor as a 38th observation (env.obs_height), Q2h from P42's weights widened
#       with zero weights on it, Q6hs-Q8hs with the training seed 1 (the nineteenth and
#       twentieth sessions'; Q8hs was shipped then);
#   Q9hs, R1t15: one more, and one with the training stall limit 1.5 s (env.waypoint_timeout_s,
#       the recipe's 2 s); R1t15 is the shipped policy (the twenty-first session's);
#   with --extra-round also E9, P11: a third such round (a trial: more random-track waypoints,
#       but the ribbon's last gate lost; results/policy/TRAINING.md);
#   with --second-round instead of the rounds: E4, P4, an expert trained from P3 (no w_next)
#       and 1.3e7 more env-steps of P3 toward it (the eleventh session's trial).
# Usage: bash benchmarks/train_expert_chain.sh OUT_DIR [--second-round | --extra-round]
# (stages already finished are skipped,
# an interrupted training stage is resumed, an interrupted expert is trained again; each stage's log is OUT_DIR/STAGE.log)
set -euo pipefail
out=${1:?usage: train_expert_chain.sh OUT_DIR [--second-round | --extra-round]}
second=${2:-}
if [[ -n "$second" && "$second" != --second-round && "$second" != --extra-round ]]; then
  echo "unknown option $second" >&2; exit 2
fi
here=$(cd "$(dirname "$0")/.." && pwd)
bin=${ASTER_JAX:-$here/.venv/bin/aster-jax}  # the README's virtual environment, or ASTER_JAX=...
mkdir -p "$out"
recipe=(--set env.obs_frame=heading --set ppo.num_envs=4096 --set ppo.num_minibatches=4
        --set ppo.num_epochs=5 --set ppo.desired_kl=0.01 --set ppo.network.init_std=1.0
        --set env.waypoint_timeout_s=2.0)

train_stage() {  # NAME ARGS...: train into OUT/NAME, or resume it, unless its policy exists
  local name=$1; shift
  if [[ -e "$out/$name/policy/network.json" ]]; then echo "$name: done"; return; fi
  echo "$name: $(date -u +%FT%TZ) start"
  if [[ -d "$out/$name/checkpoints" ]]; then
    "$bin" train --resume "$out/$name" >> "$out/$name.log" 2>&1
  else
    "$bin" train --out "$out/$name" "$@" >> "$out/$name.log" 2>&1
  fi
  echo "$name: $(date -u +%FT%TZ) end"
}

expert_iterations=2000  # Adam steps of every expert stage

expert_stage() {  # NAME FROM [ARGS...]: an expert from OUT/FROM into OUT/NAME, unless it finished there
  # finished: expert.json's last report is its run's final iteration, that run was asked for
  # $expert_iterations, and it was not interrupted
  if python3 -c 'import json, sys; e = json.load(open(sys.argv[1])); r = e["reports"][-1]; n = int(sys.argv[2])
sys.exit(e["config"]["iterations"] != n or r.get("iteration") != n or r.get("interrupted", False))' \
      "$out/$1/expert.json" "$expert_iterations" 2>/dev/null; then
    echo "$1: done"; return
  fi
  echo "$1: $(date -u +%FT%TZ) start"
  local name=$1 from=$2; shift 2
  "$bin" expert "$out/$from" --out "$out/$name" --iterations "$expert_iterations" "$@" >> "$out/$name.log" 2>&1
  echo "$name: $(date -u +%FT%TZ) end"
}

train_stage S2 "${recipe[@]}" --set ppo.total_env_steps=39321600
expert_stage E3 S2
train_stage P3 "${recipe[@]}" --set init_policy="$out/S2" --set expert_policy="$out/E3" \
  --set ppo.expert_coef=2.0 --set ppo.total_env_steps=40000000
if [[ "$second" == --second-round ]]; then  # the eleventh session's trial, from P3
  expert_stage E4 P3
  train_stage P4 "${recipe[@]}" --set init_policy="$out/P3" --set expert_policy="$out/E4" \
    --set ppo.expert_coef=2.0 --set ppo.total_env_steps=13107200
  exit 0
fi
rounds=("E7 P3 P9" "E8 P9 P10")
[[ "$second" == --extra-round ]] && rounds+=("E9 P10 P11")
for round in "${rounds[@]}"; do
  read -r e from p <<< "$round"
  expert_stage "$e" "$from" --w-next 0.05 --keep best
  train_stage "$p" "${recipe[@]}" --set init_policy="$out/$from" --set expert_policy="$out/$e" \
    --set ppo.expert_coef=2.0 --set ppo.total_env_steps=13107200
done
# P15: P10 toward E8 again, discounting at gamma 0.99
train_stage P15 "${recipe[@]}" --set ppo.gamma=0.99 --set init_policy="$out/P10" --set expert_policy="$out/E8" \
  --set ppo.expert_coef=2.0 --set ppo.total_env_steps=13107200
# the shipped chain ends with twenty-five stages of plain PPO at gamma 0.99, without the expert;
# each stage: NAME FROM ENV_STEPS [FIELD=VALUE ...] (more --set options, after the recipe's);
# P28, P29 with a smaller adaptive-learning-rate KL target (the recipe's is 0.01), P33-P40
# with the crash penalty tripled (env.r_bound, the paper's 10), P34-P40 also with a progress
# reward (env.shaping_progress; the sixteenth session's); P41e, P42 without the entropy
# bonus (ppo.entropy_coef 0, the recipe's 1e-3), P42 with the crash penalty 5x (the
# seventeenth session's); Q2h-Q8hs as P42 with the height above the floor as a 38th
# observation (env.obs_height; Q2h starts from P42's 37-input weights, widened with zero
# weights on the new input), Q6hs-Q8hs with the training seed 1 (the nineteenth and
# twentieth sessions'); Q9hs one more, and R1t15 with the training stall limit 1.5 s instead
# of the recipe's 2 s (the twenty-first session's; R1t15 is the shipped policy)
height="env.r_bound=50 env.shaping_progress=3.0 ppo.entropy_coef=0.0 env.obs_height=true"  # P42's, with the height input
for stage in "P23 P15 13107200" "P24 P23 26214400" "P25 P24 39321600" "P26 P25 39321600" \
             "P28 P26 39321600 ppo.desired_kl=0.005" "P29 P28 39321600 ppo.desired_kl=0.0025" \
             "P33 P29 39321600 env.r_bound=30" \
             "P34 P33 39321600 env.r_bound=30 env.shaping_progress=3.0" \
             "P35 P34 39321600 env.r_bound=30 env.shaping_progress=3.0" \
             "P36 P35 39321600 env.r_bound=30 env.shaping_progress=3.0" \
             "P37 P36 39321600 env.r_bound=30 env.shaping_progress=3.0" \
             "P38 P37 39321600 env.r_bound=30 env.shaping_progress=3.0" \
             "P39 P38 39321600 env.r_bound=30 env.shaping_progress=3.0" \
             "P40 P39 39000000 env.r_bound=30 env.shaping_progress=3.0" \
             "P41e P40 39000000 env.r_bound=30 env.shaping_progress=3.0 ppo.entropy_coef=0.0" \
             "P42 P41e 39000000 env.r_bound=50 env.shaping_progress=3.0 ppo.entropy_coef=0.0" \
             "Q2h P42 39000000 $height" \
             "Q3h Q2h 39000000 $height" \
             "Q4h Q3h 39000000 $height" \
             "Q5h Q4h 39000000 $height" \
             "Q6hs Q5h 39000000 $height seed=1" \
             "Q7hs Q6hs 39000000 $height seed=1" \
             "Q8hs Q7hs 39000000 $height seed=1" \
             "Q9hs Q8hs 39000000 $height seed=1" \
             "R1t15 Q9hs 39000000 $height seed=1 env.waypoint_timeout_s=1.5"; do
  read -r p from steps sets <<< "$stage"
  keep=(); [[ "$p" != P23 ]] && keep=(--set keep_checkpoints=5)  # P24 and later keep 5 checkpoints
  more=(); for kv in $sets; do more+=(--set "$kv"); done
  train_stage "$p" "${recipe[@]}" --set ppo.gamma=0.99 --set init_policy="$out/$from" --set ppo.expert_coef=0.0 \
    --set ppo.total_env_steps="$steps" "${keep[@]}" "${more[@]}"
done

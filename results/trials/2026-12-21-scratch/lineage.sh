#!/usr/bin/env bash
# lineage.sh TAG FIRST LAST [--set ...]: stages TAG{FIRST..LAST} in /work/exp, stage 1 from scratch (or from $INIT), each later one from the one before, each then evaluated on the 1000 validation tracks
# (F: `lineage.sh F 1 1 --set seed=0`; G: `... G 1 2 --set seed=0 --set env.waypoint_timeout_s=2.0`; H: `INIT=results/policy/stages/S2 ... H 1 2 --set seed=0`;
#  X: `INIT=results/policy/stages/S2 ... X 1 1 --set seed=0 --set env.obs_height=false --set expert_policy=results/policy/stages/E3 --set ppo.expert_coef=2.0`); Y: as X with `--set seed=1`
set -u
tag=$1; first=$2; last=$3; shift 3
bin=/work/main/.venv/bin/aster-jax
R=(--set env.obs_frame=heading --set ppo.num_envs=4096 --set ppo.num_minibatches=4 --set ppo.num_epochs=5
   --set ppo.desired_kl=0.01 --set ppo.network.init_std=1.0 --set ppo.gamma=0.99 --set ppo.expert_coef=0.0
   --set ppo.total_env_steps=39000000 --set keep_checkpoints=5 --set env.r_bound=50 --set env.shaping_progress=3.0
   --set ppo.entropy_coef=0.0 --set env.obs_height=true --set env.waypoint_timeout_s=1.5)
for i in $(seq $first $last); do
  name=$tag$i
  if [[ -e /work/exp/$name/policy/network.json ]]; then echo "$name done"; continue; fi
  init=()
  if (( i > 1 )); then init=(--set init_policy=/work/exp/$tag$((i-1))); elif [[ -n "${INIT:-}" ]]; then init=(--set init_policy=$INIT); fi
  echo "$name start $(date -u +%T)"
  if [[ -d /work/exp/$name/checkpoints ]]; then
    $bin train --resume /work/exp/$name --no-progress >> /work/exp/$name.log 2>&1
  else
    $bin train --out /work/exp/$name "${R[@]}" "${init[@]}" "$@" --no-progress >> /work/exp/$name.log 2>&1
  fi
  echo "$name end $(date -u +%T)"
  $bin eval /work/exp/$name --track random --seed 2 --num-tracks 1000 --no-figure --out /work/exp/ev_$name > /work/exp/$name.v1k.txt 2>&1
  echo "$name eval $(grep -i -m3 'success\|complet' /work/exp/$name.v1k.txt | tr '\n' ' ')"
done

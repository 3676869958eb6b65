#!/usr/bin/env bash
# GPU throughput against Brax's own PPO (issue 20): benchmarks/peers.py on findbox at 2048
# envs and on spots at 4096 and 16384 envs, one process per env. Run in the repo root of the
# GPU machine: `bash benchmarks/gpu_throughput.sh OUT_DIR [CODE]`; writes OUT_DIR/peers_<card>.json
# (rows are written as they finish). CODE is the commit to record where the copy has no git.
# The timeouts add up to 590 s, inside a 10-minute command.
set -u
out=${1:?usage: benchmarks/gpu_throughput.sh OUT_DIR [CODE]}
code=${2:+--code $2}
export PYTHONUNBUFFERED=1
mkdir -p "$out"
peers="python benchmarks/peers.py --out $out $code"
# findbox with today's physics defaults, plus the env-only figure of the settings before
# issue 20 (all robot geoms colliding, 6 Newton / 8 line-search iterations) from the same process.
all_geoms='["link3_elbow","link4_joint","link4_arm","link5_forearm","link6_wrist","link7_flange","hand_palm","hand_fingers"]'
timeout 330 $peers --env findbox --num-envs 2048 \
  --reference-env-overrides "{\"colliding_geoms\": $all_geoms, \"solver_iterations\": 6, \"ls_iterations\": 8}"
timeout 260 $peers --env spots --num-envs 4096 16384

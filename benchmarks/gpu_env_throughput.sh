#!/usr/bin/env bash
# Env-only and train_step throughput of the MJX envs on a GPU (RESULTS.md, "MJX environments
# on the GPU"), run in the repo root of the GPU machine; results go to $1 (a folder).
set -u
out=${1:?usage: benchmarks/gpu_env_throughput.sh OUT_DIR}
export PYTHONUNBUFFERED=1
bench="python benchmarks/steps_per_sec.py"
# Full train_step against env-only at the findbox GPU preset's num_envs (one process: ratio).
timeout 240 $bench --env findbox --parts env rollout train --num-envs 2048 --repeats 3 --json "$out/findbox_train_gpu.json"
# Env-only rollouts at four sizes for both MJX envs.
timeout 150 $bench --env findbox --parts env --num-envs 256 1024 4096 16384 --repeats 2 --json "$out/findbox_env_gpu.json"
timeout 120 $bench --env fetchslide --parts env --num-envs 256 1024 4096 16384 --repeats 2 --json "$out/fetchslide_env_gpu.json"

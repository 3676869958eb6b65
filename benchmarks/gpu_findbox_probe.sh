#!/usr/bin/env bash
# The findbox model probe for both prediction heads on the GPU machine (64 pairs per
# collector, 3000 model updates); JSON results go to the folder $1.
set -u
out=${1:?usage: benchmarks/gpu_findbox_probe.sh OUT_DIR}
export PYTHONUNBUFFERED=1
for head in mlp affine; do
  python benchmarks/findbox_model_probe.py --prediction "$head" --pairs 64 --updates 3000 --json "$out/probe_${head}_pair.json"
done

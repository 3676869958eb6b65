#!/usr/bin/env bash
# The findbox model probe for each prediction head and loss context, on the GPU machine;
# JSON results go to the folder $1.
set -u
out=${1:?usage: benchmarks/gpu_findbox_probe.sh OUT_DIR}
export PYTHONUNBUFFERED=1
probe="python benchmarks/findbox_model_probe.py --pairs 64 --updates 3000"
$probe --prediction affine --json "$out/probe_affine_pair.json"
$probe --prediction mlp --json "$out/probe_mlp_pair.json"
$probe --prediction mlp --context causal --causal-window 1 --json "$out/probe_mlp_causal1.json"
$probe --prediction affine --context causal --causal-window 1 --json "$out/probe_affine_causal1.json"

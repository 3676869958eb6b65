#!/usr/bin/env bash
# Train the findbox gpu preset for several seeds as one vmapped train_step on the GPU
# machine and pack what comes back (summaries, metrics, figures, lean policy exports;
# no full checkpoints) into $1/findbox_seeds.tar.gz.
#   bash experiments/gpu/findbox_seeds.sh OUT_DIR [extra experiments.run flags]
set -u
out=${1:?usage: experiments/gpu/findbox_seeds.sh OUT_DIR [flags]}
shift
export PYTHONUNBUFFERED=1
run_dir=runs/findbox-gpu-seeds
rm -rf "$run_dir"
python -m experiments.run --env findbox --preset gpu --seeds 0 1 2 3 --checkpoint-every 0 \
    --out "$run_dir" "$@" 2>&1 | grep -v -e "import warp" -e "^train:" | tail -n 60
tar czf "$out/findbox_seeds.tar.gz" --exclude=checkpoints "$run_dir"
cp "$run_dir/summary.json" "$out/aggregate_summary.json" 2>/dev/null
ls -la "$out"

#!/usr/bin/env bash
# One GPU call, everything small packed under OUT (at most 8 files come back), in this order:
#   1. videos through EGL of short findbox and fetchslide gpu-preset runs (experiments.render);
#   2. findbox: probe both heads, derive c_f, train seeds (experiments/gpu/findbox_session.py);
#   3. spots --preset paper, 4 seeds at the cpu preset's size.
# Each step runs only if the time it needs is left of SECONDS.
# The wheels (../shared/tools/gpu-wheels.sh) must include pyopengl, which MuJoCo's EGL renderer imports.
# Usage (after the wheel install line): bash experiments/gpu/session.sh OUT [SECONDS] [FINDBOX_ITERATIONS]
set -u
out=$1; budget=${2:-570}; iterations=${3:-60}
start=$(date +%s)
left() { echo $(( budget - ($(date +%s) - start) )); }
mark() { echo "[session] $1 at $(( $(date +%s) - start )) s" | tee -a "$out/videos/timeline.txt"; }
export MUJOCO_GL=egl
mkdir -p "$out/videos"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$out/videos/card.txt"

video() {  # ENV ITERATIONS STEPS: a short gpu-preset run of ENV, then STEPS of 2 evaluation episodes as a GIF
  timeout 150 python -m experiments.run --env "$1" --preset gpu --num-envs 1024 --iterations "$2" \
    --checkpoint-every 0 --out "runs/$1-video" > "$out/videos/$1_run.log" 2>&1
  timeout 90 python -m experiments.render "runs/$1-video" --episodes 2 --steps "$3" --width 480 --height 360 \
    --stills 6 --out "$out/videos/$1.gif" > "$out/videos/render_$1.log" 2>&1
  cp "runs/$1-video/summary.json" "$out/videos/$1_summary.json" 2>/dev/null
  mark "$1 video done"
}
[ "$(left)" -gt 120 ] && video findbox 20 100
[ "$(left)" -gt 120 ] && video fetchslide 40 50
tar czf "$out/videos.tar.gz" -C "$out" videos && rm -rf "$out/videos"

if [ "$(left)" -gt 300 ]; then
  timeout $(( $(left) - 20 )) python experiments/gpu/findbox_session.py "$out" --num-envs 1024 \
    --iterations "$iterations" --seeds 0 1 --probe-pairs 32 --probe-updates 1000 --deadline-s 0 \
    > "$out/findbox_session.log" 2>&1
  [ -f "$out/findbox_session.tar.gz" ] || tar czf "$out/findbox_partial.tar.gz" --exclude=checkpoints \
    runs/findbox-gpu-seeds 2>/dev/null
fi
if [ "$(left)" -gt 380 ]; then
  timeout $(( $(left) - 15 )) python -m experiments.run --env spots --preset paper --seeds 0 1 2 3 --num-envs 256 \
    --checkpoint-every 0 --out runs/spots-paper-gpu > "$out/spots_paper.log" 2>&1
  tar czf "$out/spots_paper.tar.gz" --exclude=policy runs/spots-paper-gpu 2>/dev/null
fi
echo "[session] end at $(( $(date +%s) - start )) s"
ls -la "$out"

#!/usr/bin/env bash
# One GPU call (<= 10 min), everything small packed under OUT (at most 8 files come back):
#   1. findbox: probe both heads, derive c_f, train seeds (experiments/gpu/findbox_session.py);
#   2. videos through EGL: findbox seed 0 of step 1, and a short fetchslide gpu-preset run;
#   3. spots --preset paper, 4 seeds at the cpu preset's size, if time is left.
# Usage (after the wheel install line): bash experiments/gpu/session.sh OUT [FINDBOX_ITERATIONS]
set -u
out=$1; iterations=${2:-60}
start=$(date +%s)
left() { echo $(( 570 - ($(date +%s) - start) )); }
export MUJOCO_GL=egl
mkdir -p "$out/videos"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$out/videos/card.txt"

timeout 330 python experiments/gpu/findbox_session.py "$out" --num-envs 1024 --iterations "$iterations" \
  --seeds 0 1 --probe-pairs 32 --probe-updates 1000 --deadline-s 0 > "$out/videos/findbox_session.log" 2>&1
echo "[session] findbox done at $(( $(date +%s) - start )) s" | tee -a "$out/videos/timeline.txt"

if [ -d runs/findbox-gpu-seeds/seed0 ] && [ "$(left)" -gt 120 ]; then
  timeout 100 python -m experiments.render runs/findbox-gpu-seeds/seed0 --episodes 2 --steps 120 \
    --width 480 --height 360 --stills 6 --out "$out/videos/findbox.gif" > "$out/videos/render_findbox.log" 2>&1
fi
echo "[session] findbox video done at $(( $(date +%s) - start )) s" | tee -a "$out/videos/timeline.txt"

if [ "$(left)" -gt 150 ]; then
  timeout 120 python -m experiments.run --env fetchslide --preset gpu --num-envs 1024 --iterations 40 \
    --checkpoint-every 0 --out runs/fetchslide-video > "$out/videos/fetchslide_run.log" 2>&1
  timeout 60 python -m experiments.render runs/fetchslide-video --episodes 3 --width 480 --height 360 \
    --stills 6 --out "$out/videos/fetchslide.gif" > "$out/videos/render_fetchslide.log" 2>&1
  cp runs/fetchslide-video/summary.json "$out/videos/fetchslide_summary.json" 2>/dev/null
fi
echo "[session] fetchslide video done at $(( $(date +%s) - start )) s" | tee -a "$out/videos/timeline.txt"
tar czf "$out/videos.tar.gz" -C "$out" videos && rm -rf "$out/videos"

if [ "$(left)" -gt 380 ]; then
  timeout $(( $(left) - 15 )) python -m experiments.run --env spots --preset paper --seeds 0 1 2 3 --num-envs 256 \
    --checkpoint-every 0 --out runs/spots-paper-gpu > "$out/spots_paper.log" 2>&1
  tar czf "$out/spots_paper.tar.gz" --exclude=policy runs/spots-paper-gpu 2>/dev/null
fi
echo "[session] end at $(( $(date +%s) - start )) s"
ls -la "$out"

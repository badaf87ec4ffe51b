#!/bin/bash
# One GPU sitting in one command (the device tool lends 15 minutes a session, a command may run
# 10): the figures issue 21 asks of a GPU, then as much training as the rest of the time allows.
# Prepared here with tools/gpu_prepare.sh; each step logs to $OUT and a failing step does not
# stop the next. Runs with the machine's own python3 (it has torch, numpy, opencv, scipy).
#   1. bench --device cuda: cube pairs per second and the FLOP rate against the matmul peak;
#   2. DTU scan 9 end to end on the GPU, defaults (the CPU figure is in docs/BENCHMARKS.md);
#   3. a fine-tune of the shipped file (l5 24, BatchNorm frozen: docs/MODEL_CARD.md, "The
#      curve on the dev half") on the GPU for the minutes left before BUDGET_S (from the start
#      of this script), a whole cosine from LR over them, batch BATCH, the torch renderer's
#      scenes mixed half and half with the carried Blender scenes (the renderer alone when none
#      were carried); the network comes back as $OUT/surfacenet_gpu.pt (fp16) with train.log (cubes per second).
#      Each call starts afresh from the shipped file.
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/gpu_out}; mkdir -p "$OUT"
PY=${PY:-python3}
T0=$(date +%s)
BUDGET_S=${BUDGET_S:-560}         # the whole command, under the device tool's 600 s
BATCH=${BATCH:-32}
DEVICE=${DEVICE:-cuda}            # DEVICE=cpu BUDGET_S=240 BATCH=2 BENCH_ARGS=--quick STEP_S=40: a dry run here
BENCH_ARGS=${BENCH_ARGS:---rounds 3}
STEP_S=${STEP_S:-150}
LR=${LR:-0.003}                   # SGD; 7e-4 at batch 4 on the CPU, scaled up for the larger batch
export PYTHONPATH=$PWD
log() { echo "$(date +%T) $*" | tee -a "$OUT/session.log"; }

log "start"; nvidia-smi -L >> "$OUT/session.log" 2>&1
$PY -c "import torch, numpy; print('torch', torch.__version__, 'cuda', torch.cuda.is_available(), 'numpy', numpy.__version__)" >> "$OUT/session.log" 2>&1

log "bench"
timeout $STEP_S $PY -m surfacenet_addon bench --json --device $DEVICE $BENCH_ARGS > "$OUT/bench.txt" 2>&1; log "bench rc=$?"

log "dtu"
timeout $STEP_S $PY -m surfacenet_addon reconstruct .gpu_carry/dtu_scan9 --format dtu --voxel-size 1.0 --nv 5 --device $DEVICE \
  --quiet --out /tmp/dtu.ply --cache /tmp/dtu.npz --report "$OUT/dtu_report.json" > "$OUT/dtu.log" 2>&1; log "dtu rc=$?"

# Training hours count optimiser steps only; leave 90 s for start-up and export.
TRAIN_MIN=$(( (BUDGET_S - ($(date +%s) - T0) - 90) / 60 ))
log "train for $TRAIN_MIN min"
[ "$TRAIN_MIN" -ge 1 ] || { log "no time left to train"; exit 0; }
rm -rf runs/gpu
DATA=()
if ls -d .gpu_carry/blender_data/scene_* > /dev/null 2>&1; then
  DATA=(--set 'blender_data=".gpu_carry/blender_data"' --set blender_mix=0.5 --set blender_held_out=0)
fi
HOURS=$($PY -c "print($TRAIN_MIN / 60)")
timeout $((BUDGET_S - ($(date +%s) - T0) - 25)) $PY -m surfacenet_addon train --out runs/gpu \
  --init surfacenet_addon/weights/surfacenet.pt --device $DEVICE --workers 0 --steps 10000000 \
  --max-minutes $((TRAIN_MIN + 1)) --set l5_channels=24 --set bn_frozen=true --set 'optimizer="sgd"' \
  --set lr=$LR --set lr_hours=$HOURS --set warmup=20 --set batch=$BATCH --set ckpt_minutes=1 \
  --set val_every=100000 "${DATA[@]}" > "$OUT/train.log" 2>&1
log "train rc=$? ($TRAIN_MIN min, ${#DATA[@]} data options)"
$PY -m surfacenet_addon train --out runs/gpu --export "$OUT/surfacenet_gpu.pt" >> "$OUT/session.log" 2>&1
log "export rc=$?"
log "done"; ls -la "$OUT" >> "$OUT/session.log"

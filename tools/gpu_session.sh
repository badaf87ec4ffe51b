#!/bin/bash
# One GPU sitting in one command (the device tool lends 15 minutes a session, a command may run
# 10): the figures issue 6 asks of a GPU, then as much training as the rest of the time allows.
# Prepared here with tools/gpu_prepare.sh; each step logs to $OUT and a failing step does not
# stop the next. Runs with the machine's own python3 (it has torch, numpy, opencv, scipy).
#   1. bench --device cuda: cube pairs per second and the FLOP rate against the matmul peak;
#   2. DTU scan 9 end to end on the GPU, defaults (the CPU figure is in docs/BENCHMARKS.md);
#   3. training resumed from the carried checkpoint, on the GPU, for the minutes left before
#      BUDGET_S (from the start of this script) with a whole cosine of its own (lr_start_hours
#      = the hours already spent) and a larger batch; the model comes back as
#      $OUT/surfacenet_gpu.pt (fp16) with its metrics.
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/gpu_out}; mkdir -p "$OUT"
PY=${PY:-python3}
T0=$(date +%s)
BUDGET_S=${BUDGET_S:-560}         # the whole command, under the device tool's 600 s
BATCH=${BATCH:-32}
DEVICE=${DEVICE:-cuda}            # DEVICE=cpu BUDGET_S=200 BATCH=2 BENCH_ARGS=--quick STEP_S=20: a dry run here
BENCH_ARGS=${BENCH_ARGS:---rounds 3}
STEP_S=${STEP_S:-150}
export PYTHONPATH=$PWD
log() { echo "$(date +%T) $*" | tee -a "$OUT/session.log"; }

log "start"; nvidia-smi -L >> "$OUT/session.log" 2>&1
$PY -c "import torch, numpy; print('torch', torch.__version__, 'cuda', torch.cuda.is_available(), 'numpy', numpy.__version__)" >> "$OUT/session.log" 2>&1

log "bench"
timeout $STEP_S $PY -m surfacenet_addon bench --json --device $DEVICE $BENCH_ARGS > "$OUT/bench.txt" 2>&1; log "bench rc=$?"

log "dtu"
timeout $STEP_S $PY -m surfacenet_addon reconstruct .gpu_carry/dtu_scan9 --format dtu --voxel-size 1.0 --nv 5 --device $DEVICE \
  --quiet --out /tmp/dtu.ply --cache /tmp/dtu.npz --report "$OUT/dtu_report.json" > "$OUT/dtu.log" 2>&1; log "dtu rc=$?"

# Training hours count optimiser steps only; leave 90 s for start-up, validation and export.
TRAIN_MIN=$(( (BUDGET_S - ($(date +%s) - T0) - 90) / 60 ))
log "train for $TRAIN_MIN min"
[ "$TRAIN_MIN" -ge 1 ] || { log "no time left to train"; exit 0; }
mkdir -p runs/gpu && cp .gpu_carry/run/last.pt runs/gpu/last.pt
E=$($PY -c "import torch; c = torch.load('runs/gpu/last.pt', map_location='cpu', weights_only=False); print(c['elapsed_s'] / 3600)" 2>>"$OUT/session.log")
if [ -n "$E" ]; then
  END=$($PY -c "print($E + $TRAIN_MIN / 60)")
  timeout $((BUDGET_S - ($(date +%s) - T0) - 25)) $PY -m surfacenet_addon train --out runs/gpu --resume --device $DEVICE --workers 0 \
    --steps 10000000 --set lr_start_hours=$E --set lr_hours=$END --set lr=0.0003 --set batch=$BATCH --set ckpt_minutes=1 > "$OUT/train.log" 2>&1
  log "train rc=$? (from $E h to $END h)"
  cp runs/gpu/metrics.jsonl "$OUT/metrics.jsonl" 2>/dev/null
  $PY - "$OUT/surfacenet_gpu.pt" >> "$OUT/session.log" 2>&1 <<'PYEOF'
import sys, torch
from surfacenet_addon.weights import save_weights
sys.path.insert(0, "benchmarks")
from select_checkpoint import load_any
ck = torch.load("runs/gpu/last.pt", map_location="cpu", weights_only=False)
save_weights(sys.argv[1], load_any("runs/gpu/last.pt"), meta={"step": ck.get("step"), "train_hours": ck.get("elapsed_s", 0) / 3600,
             "hardware": "GPU sitting (tools/gpu_session.sh)"})
print("exported", sys.argv[1], "step", ck.get("step"))
PYEOF
else
  log "no elapsed hours in the carried checkpoint: training skipped"
fi
log "done"; ls -la "$OUT" >> "$OUT/session.log"

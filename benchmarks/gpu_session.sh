#!/usr/bin/env bash
# One GPU session's measurements, as one script (prepared and tried on the CPU
# first, so that scarce GPU minutes go to the measurements):
#
#   bash benchmarks/gpu_session.sh OUT [cuda|cpu] [full|smoke]
#
# 1. render throughput on EGL against a plain pyrender loop, same run;
# 2. the demo recipe's data, rendered on EGL with every core;
# 3. data loading and training images per second on the device;
# 4. a short training of the demo recipe on the device;
# 5. fresh held-out renders (another seed, never trained on) and the paper's
#    metrics on them (ADD(-S), 2D projection, AUC);
# 6. where Blender's environment is present (pvnet-data install-cycles, or
#    $PVNET_DATA_BLENDER_PYTHON): recipes/pvnet_rendering.yaml by Cycles on the
#    device (OPTIX, else CUDA) and on the CPU cores, seconds an image of each;
# 7. which training data trains the better model (benchmarks/recipes.py): at
#    `full` its --scale gpu (640x480, 10,000 images a recipe, the paper's 200
#    epochs: many hours, far past one session; RECIPES_EPOCHS=N trains N
#    epochs instead, the same for every recipe; SKIP_RECIPES=1 leaves it out),
#    at `smoke` its --scale tiny; it runs last, after summary.json is written,
#    and lands in OUT/recipes (recipes.json, recipes.md, recipes.png).
# Everything lands in OUT; OUT/summary.json has the figures of steps 1 to 6.
# `smoke` is a dry run of the same steps (use it on a CPU with `cpu`); `full`
# is sized for about 10 minutes of an H100 with 16 cores, step 7 aside.
set -euo pipefail
OUT=${1:?usage: gpu_session.sh OUT [cuda|cpu] [full|smoke]}
DEVICE=${2:-cuda}
SCALE=${3:-full}
PY=${PY:-python}
PVNET_DATA=${PVNET_DATA:-pvnet-data}
REPO=$(cd "$(dirname "$0")/.." && pwd)
RECIPE="$REPO/recipes/demo.yaml"
CPUS=$(nproc)
if [ "$DEVICE" = cpu ]; then GL=osmesa; else GL=egl; fi
if [ "$SCALE" = smoke ]; then
  BENCH="--count 60 --repeat 1 --composites 20 --startup-count 40"
  RENDERS=24; COMPOSITES=12; HELD=8; EPOCHS=1; STEPS=3; BATCH=4; SIZE=64x64; LOAD_BATCHES=4; CYCLES_IMAGES=2
else
  BENCH="--count 2000 --repeat 1 --composites 300 --startup-count 400"
  RENDERS=2000; COMPOSITES=1000; HELD=200; EPOCHS=15; STEPS=200; BATCH=32; SIZE=128x128; LOAD_BATCHES=100
  CYCLES_IMAGES=40
fi
if [ "$SCALE" = smoke ]; then RECIPES_ARGS="--scale tiny"; else RECIPES_ARGS="--scale gpu --epochs ${RECIPES_EPOCHS:-200}"; fi
if [ "$DEVICE" = cpu ]; then CYCLES_DEVICES=""; CYCLES_WORKERS=1; else CYCLES_DEVICES="OPTIX CUDA"; CYCLES_WORKERS=1; fi
WORKERS=$(( CPUS > 2 ? CPUS - 2 : 1 ))
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
log() { echo "== $(date +%T) $*"; }

log "environment"
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>/dev/null || echo "no nvidia-smi"
  $PY -c "import torch; print('torch', torch.__version__, 'cuda', torch.cuda.is_available())"; } | tee "$OUT/environment.txt"

log "1. render throughput ($GL)"
$PY "$REPO/benchmarks/render_throughput.py" --gl "$GL" --workers "$CPUS" $BENCH --json "$OUT/render_throughput.json" \
  | tee "$OUT/render_throughput.txt"

log "2. the demo data ($RENDERS renders, $COMPOSITES composites, $GL, $CPUS workers)"
$PVNET_DATA render "$RECIPE" --quiet --gl "$GL" --workers "$CPUS" --set renders.count=$RENDERS \
  --set composites.count=$COMPOSITES --set output.dir="$OUT/data"

log "3. loading and training throughput on $DEVICE"
$PY "$REPO/benchmarks/train_throughput.py" --data "$OUT/data" --device "$DEVICE" --batch-size "$BATCH" \
  --batches "$LOAD_BATCHES" --workers "$WORKERS" --sizes "256x256,480x640" --json "$OUT/train_throughput.json" \
  | tee "$OUT/train_throughput.txt"

log "4. training on $DEVICE: $EPOCHS epochs of $STEPS steps, batch $BATCH, $SIZE"
$PVNET_DATA train "$RECIPE" --quiet --device "$DEVICE" --out "$OUT/run" --set output.dir="$OUT/data" \
  --epochs "$EPOCHS" --steps-per-epoch "$STEPS" --batch-size "$BATCH" --input-size "$SIZE" --workers "$WORKERS"

log "5. held-out renders (seed 7) and evaluation"
$PVNET_DATA render "$RECIPE" --quiet --gl "$GL" --workers "$CPUS" --set seed=7 --set renders.count=$HELD \
  --set composites.count=0 --set output.dir="$OUT/held"
$PVNET_DATA evaluate --model "$OUT/run" --data "$OUT/held" --device "$DEVICE" --out "$OUT/eval" --quiet

log "6. Cycles on $DEVICE and on the CPU (recipes/pvnet_rendering.yaml, $CYCLES_IMAGES images each)"
if $PY -c "from pvnet_data.renderers.cycles_env import blender_python; import sys; sys.exit(blender_python(required=False) is None)"; then
  for CYDEV in $CYCLES_DEVICES CPU; do
    start=$(date +%s.%N)
    if $PVNET_DATA render "$REPO/recipes/pvnet_rendering.yaml" --quiet --gl "$GL" --workers "$CYCLES_WORKERS" \
        --set renders.count=$CYCLES_IMAGES --set cycles.device=$CYDEV --set output.dir="$OUT/cycles_$CYDEV"; then
      echo "{\"device\": \"$CYDEV\", \"images\": $CYCLES_IMAGES, \"seconds\": $($PY -c "print(round($(date +%s.%N) - $start, 2))")}" \
        >> "$OUT/cycles.jsonl"
    fi
  done
else
  echo "no Blender environment: step 6 skipped (pvnet-data install-cycles needs PyPI)" | tee "$OUT/cycles_skipped.txt"
fi

$PY - "$OUT" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
rows = [json.loads(x) for x in (out / "run" / "metrics.jsonl").read_text().splitlines()]
train = [r for r in rows if r["kind"] == "train"]
summary = {
    "render_throughput": json.loads((out / "render_throughput.json").read_text()),
    "train_throughput": json.loads((out / "train_throughput.json").read_text()),
    "training": {"steps": train[-1]["step"], "last_loss": train[-1]["loss"],
                 "img_per_s_median": sorted(r["img_per_s"] for r in train)[len(train) // 2],
                 "data_wait_pct_median": sorted(r["data_wait_pct"] for r in train)[len(train) // 2],
                 "val": [r for r in rows if r["kind"] == "val"][-1:]},
    "held_out_evaluation": json.loads((out / "eval" / "results.json").read_text()),
    "cycles": [json.loads(x) for x in (out / "cycles.jsonl").read_text().splitlines()]
              if (out / "cycles.jsonl").is_file() else "skipped: no Blender environment",
}
(out / "summary.json").write_text(json.dumps(summary, indent=1))
print(json.dumps({k: summary[k] for k in ("training",)}, indent=1))
PY
log "done: $OUT/summary.json"

if [ "${SKIP_RECIPES:-0}" != 1 ]; then
  if [ "$DEVICE" = cpu ]; then CYDEV=CPU; else CYDEV=CUDA; fi
  log "7. which data trains the better model: benchmarks/recipes.py $RECIPES_ARGS on $DEVICE"
  $PY "$REPO/benchmarks/recipes.py" $RECIPES_ARGS --out "$OUT/recipes" --device "$DEVICE" --gl "$GL" \
    --cycles-device "$CYDEV" | tee "$OUT/recipes.txt"
  log "done: $OUT/recipes/recipes.json"
fi

#!/usr/bin/env bash
# The whole recipe, from nothing to the shipped model: generate -> train -> export -> evaluate.
#
#   training/recipe.sh                      # defaults below: the shipped model, 80.3 min measured on a 2-core CPU machine
#   TRAIN_MIN=10 SCENES=2000 training/recipe.sh   # a quick smaller run
#
# Budget on the 2-core machine: generating 25,000 training scenes 20-25 min, training stops gracefully
# after TRAIN_MIN minutes (the checkpoint keeps the last and the best validation epoch), export < 1 min,
# evaluation ~3 min (with the clean-segment test split, 1 min to generate, and the symmetry orders of
# the test meshes).
# Steps are skipped when their output exists (delete it to redo); RESUME=1 continues a stopped run.
# Training runs data parallel, NPROC processes x 1 thread (torchrun, gloo): on the shared 2-core machine
# that measured 520-555 samples/s against 437 for one process x 1 thread and 112 for one x 2 threads
# (other jobs running); NPROC=1 trains in one process with all cores.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PY:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python3 )}
DATA=${DATA:-data/paper}
RUN=${RUN:-runs/part-net}
MODEL=${MODEL:-models/part-perception.onnx}
NAME=${NAME:-part-perception}
VERSION=${VERSION:-1.2.0}
SCENES=${SCENES:-25000}
SEED=${SEED:-0}
TRAIN_MIN=${TRAIN_MIN:-57}
EPOCHS=${EPOCHS:-30}
LR=${LR:-1e-3}
NPROC=${NPROC:-2}
# Augmentation (0 = off, the paper's protocol): crop jitter (most shift in crop pixels, most zoom) and soft
# rotation targets (Gaussian sigma in degrees); see training/augment.py. The shipped 1.2.0 uses 4, 0.1, 5.
JITTER_SHIFT=${JITTER_SHIFT:-4}
JITTER_ZOOM=${JITTER_ZOOM:-0.1}
ROTATION_SIGMA=${ROTATION_SIGMA:-5}
# Exported weights: "model" (the last epoch, as shipped) or "best_model" (lowest validation loss).
WEIGHTS=${WEIGHTS:-model}
# The same test scenes with one clean segment per visible part: the paper's protocol.
CLEAN=${CLEAN:-$DATA-clean}
COSEG=${COSEG:-../shared/data/coseg-sample}
SAMPLE_FRAMES=${SAMPLE_FRAMES:-../shared/data/sample-frames}

step() { printf '\n== %s (%s)\n' "$1" "$(date +%H:%M:%S)"; }

step "generate $SCENES training scenes into $DATA"
if [ -f "$DATA/manifest.json" ]; then
    echo "exists: $DATA/manifest.json"
else
    "$PY" -m training.cli generate --out "$DATA" --scenes "$SCENES" --seed "$SEED" --workers 2
fi

step "train into $RUN (at most $TRAIN_MIN min)"
train_args=(train --data "$DATA" --out "$RUN" --epochs "$EPOCHS" --lr "$LR" --seed "$SEED"
            --time-limit-min "$TRAIN_MIN" --jitter-shift "$JITTER_SHIFT" --jitter-zoom "$JITTER_ZOOM"
            --rotation-sigma "$ROTATION_SIGMA")
if [ "${RESUME:-0}" = 1 ] && [ -f "$RUN/ckpt.pt" ]; then
    train_args+=(--resume)
fi
if [ "${RESUME:-0}" != 1 ] && [ -f "$RUN/ckpt.pt" ]; then
    echo "exists: $RUN/ckpt.pt (RESUME=1 to continue it)"
elif [ "$NPROC" -gt 1 ]; then
    OMP_NUM_THREADS=1 "$PY" -m torch.distributed.run --standalone --nproc_per_node "$NPROC" \
        -m training.cli "${train_args[@]}" --threads 1
else
    "$PY" -m training.cli "${train_args[@]}"
fi

step "export $MODEL"
"$PY" -m training.cli export --checkpoint "$RUN/ckpt.pt" --out "$MODEL" --name "$NAME" --version "$VERSION" --weights "$WEIGHTS"

step "evaluate on the test split (instances never seen in training)"
"$PY" -m training.cli evaluate --model "$MODEL" --data "$DATA" --split test --out "$RUN/eval"

step "evaluate on the test scenes with clean segments (the paper's protocol)"
if [ ! -f "$CLEAN/manifest.json" ]; then
    test_scenes=$("$PY" -c "import json; print(json.load(open('$DATA/manifest.json'))['counts']['test'])")
    "$PY" -m training.cli generate --out "$CLEAN" --scenes 0 --test-scenes "$test_scenes" --seed "$SEED" \
        --clean-segments --workers 2 --no-progress
fi
"$PY" -m training.cli evaluate --model "$MODEL" --data "$CLEAN" --split test --out "$RUN/eval-clean"

if [ -d "$COSEG/shapes" ]; then
    step "evaluate on frames of the real COSEG chairs"
    [ -d "$RUN/coseg-frames" ] || "$PY" -m training.cli generate --coseg "$COSEG" --out "$RUN/coseg-frames" \
        --scenes 40 --seed "$SEED"
    "$PY" -m training.cli evaluate --model "$MODEL" --frames "$RUN/coseg-frames" --out "$RUN/eval-coseg"
fi
if [ -d "$SAMPLE_FRAMES" ]; then
    step "evaluate on the independently rendered sample frames"
    "$PY" -m training.cli evaluate --model "$MODEL" --frames "$SAMPLE_FRAMES" --out "$RUN/eval-sample-frames"
fi

step "done: $MODEL; reports in $RUN/eval*/report.md and frames.md"

#!/usr/bin/env bash
# The open-taxonomy model in one training from random weights (the recipe budget of issue #13: <= 2 hours
# on the 2 cores from nothing): generate single-object and room scenes with masks of the service's own
# segmenter (cut with SEGMENTER_PARAMS, which the model then carries and serves with), train, export,
# evaluate. Each step prints its start time; steps are skipped when their output exists.
#
#   training/onestage_recipe.sh                       # defaults below
#   RUN=runs/onestage4 VERSION=1.5.0 training/onestage_recipe.sh
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PY:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python3 )}
SINGLE_DATA=${SINGLE_DATA:-data/os4-single}
ROOM_DATA=${ROOM_DATA:-data/os4-room}
SINGLE=${SINGLE:-16000}
ROOM=${ROOM:-5000}
SEGMENTER_PARAMS=${SEGMENTER_PARAMS:-'{"concavity_tolerance_deg": 4.0}'}
RUN=${RUN:-runs/onestage4}
MODEL=${MODEL:-$RUN/part-perception.onnx}
VERSION=${VERSION:-1.5.0}
EPOCHS=${EPOCHS:-12}
TRAIN_MIN=${TRAIN_MIN:-72}
SEED=${SEED:-0}

step() { printf '\n== %s (%s)\n' "$1" "$(date +%H:%M:%S)"; }

step "generate $SINGLE single-object scenes into $SINGLE_DATA"
[ -f "$SINGLE_DATA/manifest.json" ] || "$PY" -m training.cli generate --out "$SINGLE_DATA" --seed "$SEED" \
    --scenes "$SINGLE" --test-scenes 1000 --workers 2 --segmenter-masks --segmenter-params "$SEGMENTER_PARAMS" \
    --no-progress
step "generate $ROOM room scenes into $ROOM_DATA"
[ -f "$ROOM_DATA/manifest.json" ] || "$PY" -m training.cli generate --out "$ROOM_DATA" --seed "$SEED" \
    --scenes-kind room --scenes "$ROOM" --test-scenes 300 --workers 2 --segmenter-masks \
    --segmenter-params "$SEGMENTER_PARAMS" --no-progress

step "train $RUN from random weights ($EPOCHS epochs, at most $TRAIN_MIN min)"
[ -f "$RUN/ckpt.pt" ] || "$PY" -m training.cli train --data "$SINGLE_DATA" --room-data "$ROOM_DATA" --out "$RUN" \
    --lr 1e-3 --epochs "$EPOCHS" --time-limit-min "$TRAIN_MIN" --min-visible-fraction 0.15 --jitter-shift 4 \
    --jitter-zoom 0.1 --rotation-sigma 5 --threads 2 --seed "$SEED"

step "export $MODEL"
"$PY" -m training.cli export --checkpoint "$RUN/ckpt.pt" --out "$MODEL" --version "$VERSION" --weights best_model

step "evaluate: both test splits (given masks and the segmenter's), real frames"
"$PY" -m training.cli evaluate --model "$MODEL" --data "$SINGLE_DATA" --split test --out "$RUN/eval-single"
"$PY" -m training.cli evaluate --model "$MODEL" --data "$ROOM_DATA" --split test --out "$RUN/eval-room"
"$PY" -m training.cli evaluate --model "$MODEL" --data "$ROOM_DATA" --split test --mask-source segmenter \
    --out "$RUN/eval-room-segmenter"
"$PY" -m training.cli evaluate-real --model "$MODEL" --out "$RUN/eval-real"
step "done"

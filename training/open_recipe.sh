#!/usr/bin/env bash
# The open-taxonomy model (answers `unknown`, trained on the service's own segmentation too): the closed
# model of training/recipe.sh fine-tuned on single-object and room scenes with segmenter masks.
#
#   MODEL=runs/part-net/part-perception.onnx training/recipe.sh   # the closed model (1.2.0's recipe) first
#   training/open_recipe.sh          # defaults below: the open model from it, as 1.3.0 was made
#   FROM=runs/part-net-1.3/part-perception.onnx SINGLE_DATA=data/final-single3 ROOM_DATA=data/final-room3 \
#       ROOM=5000 RUN=runs/part-net-1.4 VERSION=1.4.0 TRAIN_MIN=50 training/open_recipe.sh   # 1.4.0
#   FROM=runs/part-net-1.4/part-perception.onnx SINGLE_DATA=data/os4-single ROOM_DATA=data/os4-room \
#       SINGLE=16000 SINGLE_TEST=1000 ROOM=5000 SEGMENTER_PARAMS='{"concavity_tolerance_deg": 4.0}' \
#       RUN=runs/ft5 VERSION=1.5.0 TRAIN_MIN=55 LR=1e-4 training/open_recipe.sh   # the shipped 1.5.0
#   FROM= LR=1e-3 EPOCHS=12 TRAIN_MIN=72 SINGLE=16000 ... training/open_recipe.sh   # one training from
#       random weights (the recipe budget of issue #13; models/experiments.md)
#
# 1.4.0 is 1.3.0 fine-tuned once more on masks of the segmenter as it now serves (see models/README.md):
# 1.3.0's own masks came from the segmenter before its room rules, so the first line no longer makes
# exactly those; both lines train on the masks of today's segmenter. Measured for 1.4.0 (2026-12-15, quiet
# machine): generation 4.9 + 10.7 min, training 50 min, the evaluations about 2 min.
#
# Steps: generate SINGLE single-object and ROOM room scenes, both with `--segmenter-masks` (rows made by
# service.segmentation beside the corrupted-truth ones); fine-tune FROM (an exported closed model; its
# heads grow to the open taxonomy, training.warm_start; empty FROM: random weights) for at most EPOCHS epochs
# and TRAIN_MIN minutes, leaving out objects
# under 15% visible; export; evaluate on both test splits, the service's own segmentation (mask-free) and
# the real frames. Measured 2026-12-15 on the 2-core machine with other jobs running: generation 30 min,
# training 48 min. Steps are skipped when their output exists.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PY:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python3 )}
SINGLE_DATA=${SINGLE_DATA:-data/final-single2}
ROOM_DATA=${ROOM_DATA:-data/final-room}
SINGLE=${SINGLE:-6000}
ROOM=${ROOM:-3000}
SINGLE_TEST=${SINGLE_TEST:-200}
# SegmenterParams fields (JSON) the segmenter masks are cut with, which the model then carries; empty: the defaults
SEGMENTER_PARAMS=${SEGMENTER_PARAMS:-}
FROM=${FROM-runs/part-net/part-perception.onnx}
RUN=${RUN:-runs/part-net-1.3}
MODEL=${MODEL:-$RUN/part-perception.onnx}
VERSION=${VERSION:-1.3.0}
TRAIN_MIN=${TRAIN_MIN:-48}
LR=${LR:-3e-4}
EPOCHS=${EPOCHS:-40}
SEED=${SEED:-0}

step() { printf '\n== %s (%s)\n' "$1" "$(date +%H:%M:%S)"; }

masks=(--segmenter-masks ${SEGMENTER_PARAMS:+--segmenter-params "$SEGMENTER_PARAMS"})
init=()
if [ -n "$FROM" ]; then
    [ -f "$FROM" ] || { echo "no closed model at $FROM: run MODEL=$FROM training/recipe.sh first" >&2; exit 1; }
    init=(--init-from "$FROM")
fi

step "generate $SINGLE single-object scenes into $SINGLE_DATA and $ROOM room scenes into $ROOM_DATA"
[ -f "$SINGLE_DATA/manifest.json" ] || "$PY" -m training.cli generate --out "$SINGLE_DATA" --seed "$SEED" \
    --scenes "$SINGLE" --test-scenes "$SINGLE_TEST" --workers 2 "${masks[@]}" --no-progress
[ -f "$ROOM_DATA/manifest.json" ] || "$PY" -m training.cli generate --out "$ROOM_DATA" --seed "$SEED" \
    --scenes-kind room --scenes "$ROOM" --test-scenes 300 --workers 2 "${masks[@]}" --no-progress

step "train ${FROM:-random weights} into $RUN (at most $EPOCHS epochs and $TRAIN_MIN min)"
[ -f "$RUN/ckpt.pt" ] || "$PY" -m training.cli train --data "$SINGLE_DATA" --room-data "$ROOM_DATA" \
    "${init[@]}" --out "$RUN" --lr "$LR" --epochs "$EPOCHS" --time-limit-min "$TRAIN_MIN" \
    --min-visible-fraction 0.15 --jitter-shift 4 --jitter-zoom 0.1 --rotation-sigma 5 --threads 2 --seed "$SEED"

step "export $MODEL"
"$PY" -m training.cli export --checkpoint "$RUN/ckpt.pt" --out "$MODEL" --version "$VERSION" --weights best_model

step "evaluate: room test split (given masks), single-object test split, mask-free, real frames"
"$PY" -m training.cli evaluate --model "$MODEL" --data "$ROOM_DATA" --split test --out "$RUN/eval-room"
"$PY" -m training.cli evaluate --model "$MODEL" --data "$SINGLE_DATA" --split test --out "$RUN/eval-single"
"$PY" -m training.cli evaluate --model "$MODEL" --data "$ROOM_DATA" --split test --mask-source segmenter \
    --out "$RUN/eval-room-segmenter"
"$PY" -m training.cli evaluate-real --model "$MODEL" --out "$RUN/eval-real"

step "done: $MODEL; reports in $RUN/eval*/"

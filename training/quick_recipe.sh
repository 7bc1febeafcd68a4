#!/usr/bin/env bash
# Five-minute training: see the whole loop work before the 80-minute recipe (training/recipe.sh).
#
#   training/quick_recipe.sh                 # 1,000 scenes, 3 minutes of training, into runs/quick
#   SCENES=1000 TRAIN_MIN=10 training/quick_recipe.sh
#
# generate SCENES training scenes -> train at most TRAIN_MIN minutes (one process) -> export into the run
# folder (RUN/part-perception.onnx; the shipped models/ stays as it is) -> evaluate on the test split ->
# print how to serve the model. Every step is redone (the data is kept when DATA/manifest.json exists).
# TRAIN_ARGS adds options to `part-train train` (e.g. a smaller net for tests/test_quick_recipe.py).
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PY:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python3 )}
SCENES=${SCENES:-1000}
TRAIN_MIN=${TRAIN_MIN:-3}
EPOCHS=${EPOCHS:-30}
SEED=${SEED:-0}
WORKERS=${WORKERS:-2}
DATA=${DATA:-data/quick}
RUN=${RUN:-runs/quick}
# The shipped model's augmentation (crop jitter, soft rotation targets): on a small data set it also keeps
# the validation loss falling for longer.
TRAIN_ARGS=${TRAIN_ARGS:---jitter-shift 4 --jitter-zoom 0.1 --rotation-sigma 5}

step() { printf '\n== %s (%s)\n' "$1" "$(date +%H:%M:%S)"; }
start=$(date +%s)

step "generate $SCENES training scenes into $DATA"
if [ -f "$DATA/manifest.json" ]; then
    echo "exists: $DATA/manifest.json"
else
    "$PY" -m training.cli generate --out "$DATA" --scenes "$SCENES" --seed "$SEED" --workers "$WORKERS" --no-progress
fi

step "train into $RUN (at most $TRAIN_MIN min)"
rm -f "$RUN/ckpt.pt" "$RUN/log.jsonl"
# shellcheck disable=SC2086  # TRAIN_ARGS is a list of options
"$PY" -m training.cli train --data "$DATA" --out "$RUN" --epochs "$EPOCHS" --seed "$SEED" \
    --time-limit-min "$TRAIN_MIN" $TRAIN_ARGS

step "export into $RUN"
"$PY" -m training.cli export --checkpoint "$RUN/ckpt.pt" --version 0.0.0-quick --weights best_model

step "evaluate on the test split (instances never seen in training)"
"$PY" -m training.cli evaluate --model "$RUN/part-perception.onnx" --data "$DATA" --split test --out "$RUN/eval" \
    --no-symmetry

step "done in $(( $(date +%s) - start )) s"
cat <<EOF
model:   $RUN/part-perception.onnx
curves:  $RUN/curves.png
report:  $RUN/eval/report.md
serve it: part-serve --model $RUN/part-perception.onnx
EOF

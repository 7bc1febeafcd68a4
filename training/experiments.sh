#!/usr/bin/env bash
# The paper's experiments on our data: five short training runs, each evaluated on the test split
# (instances never seen in training) and, when CLEAN holds it, the same split with clean segments
# (the paper's protocol), then the table in models/experiments.md.
#
#   training/experiments.sh                     # EXP_MIN minutes and EXP_PARTS training parts per run
#   DATA=data/paper EXP_MIN=6 training/experiments.sh
#
# Needs the dataset (part-train generate) and, for the best-model rows, the shipped model's evaluation.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PY:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python3 )}
DATA=${DATA:-data/paper}
RUNS=${RUNS:-runs}
EXP_MIN=${EXP_MIN:-6}
EXP_PARTS=${EXP_PARTS:-40000}
CLEAN=${CLEAN:-data/paper-clean}
BEST=${BEST:-models/eval/results.json}
BEST_CLEAN=${BEST_CLEAN:-models/eval-clean/results.json}

run() {
    local name=$1; shift
    local dir="$RUNS/exp-$name"
    printf '\n== %s (%s)\n' "$name" "$(date +%H:%M:%S)"
    if [ ! -f "$dir/ckpt.pt" ]; then
        "$PY" -m training.cli train --data "$DATA" --out "$dir" --time-limit-min "$EXP_MIN" \
            --max-train-parts "$EXP_PARTS" --max-val-parts 4000 "$@"
    fi
    "$PY" -m training.cli export --checkpoint "$dir/ckpt.pt" --out "$dir/model.onnx" --name "exp-$name" --version 1.0.0
    "$PY" -m training.cli evaluate --model "$dir/model.onnx" --data "$DATA" --split test --out "$dir/eval"
    if [ -f "$CLEAN/manifest.json" ]; then
        "$PY" -m training.cli evaluate --model "$dir/model.onnx" --data "$CLEAN" --split test --out "$dir/eval-clean"
    fi
}

run class-intensity --inputs intensity --heads object_class
run full-mask --inputs mask --heads full_part
run reduced-mask --inputs mask --heads reduced_part
run rotation-binned --inputs mask,intensity,depth,normals --heads rotation --rotation-mode binned
run rotation-regression --inputs mask,intensity,depth,normals --heads rotation --rotation-mode regression

mkdir -p models/experiments
for dir in "$RUNS"/exp-*/eval "$RUNS"/exp-*/eval-clean; do
    [ -f "$dir/results.json" ] || continue
    name=$(basename "$(dirname "$dir")")
    suffix=${dir##*/eval}
    cp "$dir/results.json" "models/experiments/$name$suffix.json"
done
"$PY" -m training.cli experiments-report --runs "$RUNS" --best "$BEST" --best-clean "$BEST_CLEAN" \
    --out models/experiments.md
printf '\nProduced by `EXP_MIN=%s EXP_PARTS=%s DATA=%s training/experiments.sh`.\n' "$EXP_MIN" "$EXP_PARTS" "$DATA" >> models/experiments.md

#!/usr/bin/env bash
# Regenerates the source zoo in sources/ (`make sources`): distils six Meta-World scripted
# policies into actors with a learned σ (`iob sources distill`), evaluates each on its own
# task and on six targets, and the scripted policies on the same targets (`iob sources
# eval`), then prints the success table that sources/README.md holds.
#
#   bash deploy/sources.sh [--episodes N] [--epochs E] [--eval-episodes K] [--seed S] [--out DIR]
#
# Results: DIR/<task>.safetensors and DIR/<task>.json per source, DIR/eval.jsonl (one
# `iob sources eval --json` line per pair) and DIR/table.md. Needs jq for the table.
set -euo pipefail

IOB=${IOB:-target/release/iob}
EPISODES=100
EPOCHS=50
EVAL_EPISODES=20
SEED=0
OUT=sources
while [[ $# -gt 0 ]]; do
    case "$1" in
        --episodes) EPISODES=$2; shift 2 ;;
        --epochs) EPOCHS=$2; shift 2 ;;
        --eval-episodes) EVAL_EPISODES=$2; shift 2 ;;
        --seed) SEED=$2; shift 2 ;;
        --out) OUT=$2; shift 2 ;;
        *) echo "unknown argument $1 (see the header of $0)" >&2; exit 2 ;;
    esac
done
command -v jq >/dev/null || { echo "deploy/sources.sh needs jq (apt-get install jq)" >&2; exit 1; }
[[ -x $IOB ]] || { echo "$IOB is missing: run make build" >&2; exit 1; }

SOURCES=(reach-v3 push-v3 pick-place-v3 drawer-close-v3 push-wall-v3 coffee-button-v3)
TARGETS=(hammer-v3 peg-insert-side-v3 pick-place-wall-v3 push-wall-v3 shelf-place-v3 push-back-v3)
mkdir -p "$OUT"
: > "$OUT/eval.jsonl"

for task in "${SOURCES[@]}"; do
    "$IOB" sources distill --task "$task" --out "$OUT/$task.safetensors" \
        --episodes "$EPISODES" --epochs "$EPOCHS" --seed "$SEED" --eval-episodes "$EVAL_EPISODES"
done

for task in "${SOURCES[@]}"; do
    for target in "$task" "${TARGETS[@]}"; do
        for source in "$OUT/$task.safetensors" "scripted:$task"; do
            "$IOB" sources eval --source "$source" --task "$target" \
                --episodes "$EVAL_EPISODES" --seed "$SEED" --json >> "$OUT/eval.jsonl"
        done
    done
done

# One row per source: distilled / scripted success on its own task and on each target.
{
    printf '| source | own task |'
    printf ' %s |' "${TARGETS[@]}"
    printf '\n|---|---:|'
    printf -- '---:|%.0s' "${TARGETS[@]}"
    printf '\n'
    for task in "${SOURCES[@]}"; do
        printf '| %s |' "$task"
        for target in "$task" "${TARGETS[@]}"; do
            cell=$(jq -rs --arg d "$OUT/$task.safetensors" --arg s "scripted:$task" --arg t "$target" '
                (map(select(.task == $t and .source == $d))[0].success_rate) as $dist
                | (map(select(.task == $t and .source == $s))[0].success_rate) as $scr
                | "\($dist) / \($scr)"' "$OUT/eval.jsonl")
            printf ' %s |' "$cell"
        done
        printf '\n'
    done
} | tee "$OUT/table.md"

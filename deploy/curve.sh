#!/usr/bin/env bash
# SAC vs IOB learning curve on push-back-v3 (`make curve`): for each seed, trains the SAC
# and IOB arms (configs/curve-push-back-{sac,iob}.toml) side by side with `iob train`, then
# prints steps to first success, the success rate at every evaluation, the final success
# rate and IOB's guidance fractions. `--report DIR` only prints the table for run folders
# already under DIR. `--task T` runs the same two configs on another Meta-World task (the
# configs, with `task` replaced, are written into the output folder).
#
#   bash deploy/curve.sh [--out DIR] [--steps N] [--task T] [SEED ...]   (default seeds: 1 2)
#   bash deploy/curve.sh --report DIR
set -euo pipefail
cd "$(dirname "$0")/.."

iob=target/release/iob
out="runs/curve-$(date +%Y%m%d-%H%M%S)"
steps=""
task=""
report_only=""
seeds=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --out) out="$2"; shift 2 ;;
    --steps) steps="$2"; shift 2 ;;
    --task) task="$2"; shift 2 ;;
    --report) out="$2"; report_only=1; shift 2 ;;
    -h|--help) sed -n '2,11p' "$0"; exit 0 ;;
    -*) echo "curve.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
    *) seeds+=("$1"); shift ;;
  esac
done
[[ ${#seeds[@]} -gt 0 ]] || seeds=(1 2)

if [[ -z "$report_only" ]]; then
  [[ -x "$iob" ]] || { echo "curve.sh: $iob is missing; run make build first" >&2; exit 1; }
  mkdir -p "$out"
  configs=configs name=curve-push-back
  if [[ -n "$task" ]]; then
    "$iob" env list | grep -qx "$task" || { echo "curve.sh: unknown task $task (see: $iob env list)" >&2; exit 2; }
    mkdir -p "$out/configs"
    for arm in sac iob; do
      written="$out/configs/curve-$task-$arm.toml"
      sed -e "s/^task = \"push-back-v3\"/task = \"$task\"/" -e "s/^name = \"curve-push-back-/name = \"curve-$task-/" \
        "configs/curve-push-back-$arm.toml" >"$written"
      grep -q "^task = \"$task\"" "$written" || { echo "curve.sh: could not set the task in $written" >&2; exit 1; }
    done
    configs="$out/configs" name="curve-$task"
  fi
  for seed in "${seeds[@]}"; do
    pids=()
    for arm in sac iob; do
      "$iob" train --config "$configs/$name-$arm.toml" --seed "$seed" \
        ${steps:+--steps "$steps"} --out "$out/$arm-seed$seed" --no-progress --json \
        >"$out/$arm-seed$seed.json" 2>"$out/$arm-seed$seed.log" &
      pids+=($!)
    done
    echo "seed $seed: training SAC and IOB side by side (logs in $out/)" >&2
    for pid in "${pids[@]}"; do
      wait "$pid" || { echo "curve.sh: a run failed; see $out/*-seed$seed.log" >&2; exit 1; }
    done
  done
fi

[[ -d "$out" ]] || { echo "curve.sh: no run folder $out" >&2; exit 1; }
printf '%-4s %-5s %-14s %-8s %-8s %s\n' arm seed first_success final best "success at each evaluation (env step:rate)"
for run in "$out"/*-seed*/; do
  run="${run%/}"
  name="$(basename "$run")"
  arm="${name%%-seed*}"; seed="${name##*-seed}"
  [[ -f "$run/eval.csv" ]] || continue
  awk -F, -v arm="$arm" -v seed="$seed" '
    NR == 1 { next }
    { curve = curve sprintf(" %d:%.1f", $1, $2); final = $2; if ($2 > best) best = $2
      if (first == "" && $2 > 0) first = $1 }
    END { printf "%-4s %-5s %-14s %-8.2f %-8.2f%s\n", arm, seed, (first == "" ? "never" : first), final, best, curve }
  ' "$run/eval.csv"
done
# Guidance fractions (the paper's Figure 5 data): mean over IOB's last 10 logged rows.
for run in "$out"/iob-seed*/; do
  [[ -f "$run/updates.csv" ]] || continue
  awk -F, -v run="$(basename "$run")" '
    NR == 1 { for (i = 1; i <= NF; i++) if ($i ~ /^guidance_/) { col[i] = substr($i, 10); n++ }; nf = NF; next }
    { rows[NR] = $0 }
    END {
      if (n == 0) exit
      from = NR - 9 < 2 ? 2 : NR - 9
      line = ""
      for (i = 1; i <= nf; i++) { if (!(i in col)) continue; s = 0; k = 0
        for (r = from; r <= NR; r++) { split(rows[r], f, ","); if (f[i] != "") { s += f[i]; k++ } }
        line = line sprintf(" %s %.3f", col[i], k ? s / k : 0) }
      printf "%s guidance fractions (last rows):%s\n", run, line
    }' "$run/updates.csv"
done

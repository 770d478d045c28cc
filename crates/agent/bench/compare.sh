#!/usr/bin/env bash
# Interleaved comparison of `iob bench learner` (fp32 and bf16 guidance) with the plain
# PyTorch baseline on the same machine, in the same run: ROUNDS rounds of each, one JSON
# line per measurement. Usage: crates/agent/bench/compare.sh [ROUNDS] [B] [H] [ITERS]
set -euo pipefail
ROUNDS=${1:-3}; B=${2:-1280}; H=${3:-400}; ITERS=${4:-5}
ROOT=$(cd "$(dirname "$0")/../../.." && pwd)
IOB=${IOB:-$ROOT/target/release/iob}
PY=${IOB_PYTHON:-python3}
uptime
for r in $(seq "$ROUNDS"); do
  "$IOB" bench learner --batch "$B" --hidden "$H" --iters "$ITERS" --json | sed 's/^/{"impl":"iob-fp32",/; s/,{/,/'
  "$IOB" bench learner --batch "$B" --hidden "$H" --iters "$ITERS" --json --guidance-precision bf16 | sed 's/^/{"impl":"iob-bf16",/; s/,{/,/'
  "$PY" "$ROOT/crates/agent/bench/iob_update.py" --batch "$B" --hidden "$H" --iters "$ITERS" --json
done
uptime

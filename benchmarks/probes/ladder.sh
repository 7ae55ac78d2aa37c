#!/usr/bin/env bash
# The model-free ladder (issue 12): every rung's default sweep (five seeds), each resumable, with
# its wall time in OUT/times.tsv; then `benchmarks/probes/ladder.py OUT` prints the one table.
# Usage: benchmarks/probes/ladder.sh [OUT]
set -euo pipefail
out=${1:-runs/ladder}
mixioc=${MIXIOC:-.venv/bin/mixioc}
mkdir -p "$out"
run() {  # name, then reproduce's arguments
  local name=$1; shift
  [ -s "$out/$name/summary.json" ] && return 0  # finished before
  local started=$(date +%s)
  "$mixioc" reproduce "$@" --out "$out/$name" --no-progress > "$out/$name.log" 2>&1
  printf '%s\t%s\t%s\n' "$name" "$(( $(date +%s) - started ))" "$*" >> "$out/times.tsv"
}
run pendulum-learned pendulum-learned
run inverted-pendulum inverted-pendulum
run inverted-double-pendulum inverted-double-pendulum
# Tuned BC never reads G: on the pendulum its sweep of the known task's draws serves both.
run pendulum-bc-tuned pendulum --methods bc-tuned
run inverted-pendulum-coverage inverted-pendulum-coverage
run inverted-double-pendulum-coverage inverted-double-pendulum-coverage
run hopper-coverage hopper-coverage
run hopper-coverage-squashed hopper-coverage --ablation squashed
# Walker2d: the squashed form only (Hopper's better one), and BC and the tuned BC on its draws.
run walker2d-coverage-squashed walker2d-coverage --ablation squashed
run walker2d-coverage-bc-tuned walker2d-coverage --methods bc,bc-tuned
# V and the dynamic network fitted together (squashed form, beta 0.1), on the same draws.
run hopper-coverage-joint hopper-coverage --ablation joint
run walker2d-coverage-joint walker2d-coverage --ablation joint
.venv/bin/python benchmarks/probes/ladder.py "$out"

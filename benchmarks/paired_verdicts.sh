#!/usr/bin/env bash
# The sweeps RESULTS' verdicts rest on, at ten seeds (0-9) on the paired design of issue 11:
# each `mixioc reproduce` resumes where it stopped, so running this again finishes what an
# interrupted run left. Wall times go to OUT/times.tsv. Usage: benchmarks/paired_verdicts.sh [OUT]
set -euo pipefail
out=${1:-runs/verdicts}
mixioc=${MIXIOC:-.venv/bin/mixioc}
mkdir -p "$out"
run() {  # name, then reproduce's arguments
  local name=$1; shift
  [ -s "$out/$name/summary.json" ] && return 0  # finished before
  local started=$(date +%s)
  "$mixioc" reproduce "$@" --seeds 0-9 --out "$out/$name" --no-progress > "$out/$name.log" 2>&1
  printf '%s\t%s\t%s\n' "$name" "$(( $(date +%s) - started ))" "$*" >> "$out/times.tsv"
}
run pendulum pendulum
run hopper hopper
run pendulum-unbounded pendulum --unbounded
run pendulum-label-flip pendulum --mode label-flip
run pendulum-ablation-no-hinge pendulum --ablation no-hinge
run pendulum-ablation-box-normaliser pendulum --ablation box-normaliser
# Walker2d at the N its verdict rests on only (the full grid at ten seeds costs about 40 min).
run walker2d walker2d --n-pairs 120 --extended-pairs 1000,10000
# Is the verdict a matter of the recorded hyper-parameters? Search again on this design and
# machine (seeds 1000 and 1001, validation starts), then rerun the three methods on them.
if [ ! -s "$out/search-pendulum.json" ]; then
  started=$(date +%s)
  "$mixioc" search pendulum --out "$out/search-pendulum.json" --no-progress \
    > "$out/search-pendulum.log" 2>&1
  printf '%s\t%s\t%s\n' search-pendulum "$(( $(date +%s) - started ))" "search pendulum" \
    >> "$out/times.tsv"
fi
run pendulum-retuned pendulum --hyperparameters "$out/search-pendulum.json" \
  --methods iocfdmq,iocfod,bc
# The default protocol (five seeds) as `make demo`'s full counterpart runs it, for its wall
# time (warm compilation cache) and to check that a cell does not depend on the seeds beside it.
if [ ! -s "$out/pendulum-default/summary.json" ]; then
  started=$(date +%s)
  "$mixioc" reproduce pendulum --out "$out/pendulum-default" --no-progress \
    > "$out/pendulum-default.log" 2>&1
  printf '%s\t%s\t%s\n' pendulum-default "$(( $(date +%s) - started ))" "reproduce pendulum" \
    >> "$out/times.tsv"
fi
run pendulum-ablation-no-hinge-optimal-normaliser pendulum --ablation no-hinge-optimal-normaliser
run pendulum-ablation-raw-loss pendulum --ablation raw-loss
run pendulum-ablation-no-hinge-optimal-regulariser pendulum --ablation no-hinge-optimal-regulariser
run pendulum-unbounded-ablation-box-normaliser pendulum --unbounded --ablation box-normaliser

#!/usr/bin/env bash
# The sweeps RESULTS' verdicts rest on, at ten seeds (0-9) on the paired design of issue 11:
# each `mixioc reproduce` resumes where it stopped, so running this again finishes what an
# interrupted run left. Wall times go to OUT/times.tsv. Usage: benchmarks/probes/paired_verdicts.sh [OUT]
set -euo pipefail
out=${1:-runs/verdicts}
mixioc=${MIXIOC:-.venv/bin/mixioc}
mkdir -p "$out"
timed() {  # name, the file that says it finished, then the mixioc command
  local name=$1 done=$2; shift 2
  [ -s "$done" ] && return 0  # finished before
  local started=$(date +%s)
  "$mixioc" "$@" --no-progress > "$out/$name.log" 2>&1
  printf '%s\t%s\t%s\n' "$name" "$(( $(date +%s) - started ))" "$*" >> "$out/times.tsv"
}
run() {  # name, then reproduce's arguments, at ten seeds
  local name=$1; shift
  timed "$name" "$out/$name/summary.json" reproduce "$@" --seeds 0-9 --out "$out/$name"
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
timed search-pendulum "$out/search-pendulum.json" search pendulum \
  --out "$out/search-pendulum.json"
run pendulum-retuned pendulum --hyperparameters "$out/search-pendulum.json" \
  --methods iocfdmq,iocfod,bc
# The default protocol (five seeds) as `make demo`'s full counterpart runs it, for its wall
# time (warm compilation cache) and to check that a cell does not depend on the seeds beside it.
timed pendulum-default "$out/pendulum-default/summary.json" reproduce pendulum \
  --out "$out/pendulum-default"
run pendulum-ablation-no-hinge-optimal-normaliser pendulum --ablation no-hinge-optimal-normaliser
run pendulum-ablation-raw-loss pendulum --ablation raw-loss
run pendulum-ablation-no-hinge-optimal-regulariser pendulum --ablation no-hinge-optimal-regulariser
run pendulum-unbounded-ablation-box-normaliser pendulum --unbounded --ablation box-normaliser

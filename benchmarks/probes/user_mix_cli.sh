#!/usr/bin/env bash
# Issue 30's recipe through the command line, on the library's defaults: record 10 noisy
# expert episodes (optimal) and 100 random ones (sub-optimal), fit each method at
# initialisation seeds 0-4 on both files, evaluate each on 10 test episodes.
#   bash benchmarks/probes/user_mix_cli.sh [Hopper-v5|Walker2d-v5] [OUT]
# Prints one line per (method, seed) and writes OUT/scores.csv (resumes: a model already
# evaluated is not fitted again).
set -euo pipefail
ENV=${1:-Hopper-v5}
OUT=${2:-runs/user-mix-cli/$ENV}
MIXIOC=${MIXIOC:-.venv/bin/mixioc}
case $ENV in
  Hopper-v5) EXPERT=hopper; RANDOM_POLICY=random3 ;;
  Walker2d-v5) EXPERT=walker2d; RANDOM_POLICY=random6 ;;
  *) echo "unknown environment $ENV" >&2; exit 2 ;;
esac
POLICIES=benchmarks/probes/policies.py
mkdir -p "$OUT"
[ -f "$OUT/opt.npz" ] || $MIXIOC record "$ENV" --policy "$POLICIES:$EXPERT" --episodes 10 \
  --seed 1000 --noise 0.3 --label optimal --out "$OUT/opt.npz" --no-progress
[ -f "$OUT/sub.npz" ] || $MIXIOC record "$ENV" --policy "$POLICIES:$RANDOM_POLICY" \
  --episodes 100 --seed 2000 --label suboptimal --out "$OUT/sub.npz" --no-progress
[ -f "$OUT/scores.csv" ] || echo "method,seed,normalized_score" > "$OUT/scores.csv"
for method in ${METHODS:-iocfdmq iocfod bc}; do
  for seed in 0 1 2 3 4; do
    if grep -q "^$method,$seed," "$OUT/scores.csv"; then continue; fi
    $MIXIOC fit "$OUT/opt.npz" "$OUT/sub.npz" --env "$ENV" --method "$method" --seed "$seed" \
      --out "$OUT/$method-$seed.npz" > /dev/null
    $MIXIOC evaluate "$OUT/$method-$seed.npz" --env "$EXPERT" --episodes 10 \
      --json "$OUT/$method-$seed.json" > /dev/null
    score=$(python3 -c "import json,sys; print(round(json.load(open(sys.argv[1]))['normalized_score'], 4))" "$OUT/$method-$seed.json")
    echo "$method,$seed,$score" >> "$OUT/scores.csv"
    echo "$method seed $seed: $score"
  done
done

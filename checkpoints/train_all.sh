#!/usr/bin/env bash
# Train (or resume) the five leave-one-out S-GAN models one after another, committing each
# checkpoint as it finishes. Usage: bash checkpoints/train_all.sh MINUTES_PER_MODEL [SCENES...]
# Rerunning the same command resumes every model from its last training state.
set -u
cd "$(dirname "$0")/.."
minutes=${1:-12}
shift || true
scenes=${*:-eth hotel univ zara1 zara2}
data=${CROWDJAX_DATA:-../shared/datasets/eth_ucy}
for scene in $scenes; do
  out=checkpoints/sgan_$scene
  echo "=== $scene $(date -u +%FT%TZ)"
  crowdjax train --scene "$scene" --data "$data" --out "$out" \
    --g-lr 1e-3 --eval-every 50 --max-minutes "$minutes" || { echo "failed: $scene"; continue; }
  for attempt in 1 2 3 4 5 6 7 8 9 10; do
    git add "$out" && git commit -q -m "S-GAN checkpoint sgan_$scene (+${minutes} min of training)" -- "$out" && break
    sleep 5
  done
done
echo "=== done $(date -u +%FT%TZ)"

#!/bin/bash
# A/B: the experiment runner one run per job (--batch 1) against seeds in lockstep (--batch 4),
# the CPU profile's excavate-1, seeds 0-3, the three map-free methods, 10 epochs, two pool workers.
cd "$(dirname "$0")/.."
C=".venv/bin/python -m celebi.cli"
OUT=${1:-/tmp/lockstep-ab-$$}; mkdir -p $OUT   # the folders, logs and times.txt (docs/data/lockstep_ab.json: a run of it)
.venv/bin/python -c "from celebi.tasks.profiles import load_profile; print(load_profile('cpu').ensure_tasks())" > $OUT/generate.log 2>&1
for b in 1 4 1 4; do
  d=$OUT/b$b-$RANDOM
  s=$(date +%s.%N)
  $C experiment --out $d --profile cpu --tasks excavate-1 --seeds 0-3 --held-out 2-3 \
     --methods rmsprop-0.1,rmsprop-0.01,cma-es --epochs 10 --workers 2 --batch $b > $d.log 2>&1
  e=$(date +%s.%N)
  echo "batch $b wall $(echo "$e - $s" | bc) s load $(cut -d' ' -f1-3 /proc/loadavg)" | tee -a $OUT/times.txt
done

#!/bin/bash
# One seed of the old/new quality comparison, run from the repository root with the venv active:
#   OLD=../old OUT=runs/quality_10seeds experiments/results/quality_10seeds/job.sh old|new SEED
# OLD: a checkout of 26cfca9 (git worktree add ../old 26cfca9); OUT: where the checkpoints and logs go.
set -u
path=$1; seed=$2
here=$(cd "$(dirname "$0")" && pwd)
OLD=${OLD:-../old}; OUT=${OUT:-runs/quality_10seeds}
mkdir -p "$OUT"
if [ "$path" = old ]; then
  PYTHONPATH=$OLD python "$here/old_ckpt.py" "$seed" "$OUT/old_seed_$seed" > "$OUT/old_seed_$seed.log" 2>&1
else
  python "$here/new_ckpt.py" "$seed" "$OUT/new_seed_$seed" > "$OUT/new_seed_$seed.log" 2>&1
fi
echo "$path $seed rc $? $(date +%T)" >> "$OUT/done.txt"

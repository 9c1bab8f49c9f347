#!/bin/bash
path=$1; seed=$2
cd /work/main && source .venv/bin/activate
if [ "$path" = old ]; then
  PYTHONPATH=/tmp/s5/old python /tmp/s5/old_ckpt.py $seed /tmp/s5/conf/old_seed_$seed > /tmp/s5/conf/old_seed_$seed.log 2>&1
else
  python /tmp/s5/new_ckpt.py $seed /tmp/s5/conf/new_seed_$seed > /tmp/s5/conf/new_seed_$seed.log 2>&1
fi
echo "$path $seed rc $? $(date +%T)" >> /tmp/s5/conf/done.txt

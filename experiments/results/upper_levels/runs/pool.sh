#!/bin/bash
# Start each job of the list once fewer than 2 training runs are alive (shares the 2 cores with other queues).
cd /work/main && source .venv/bin/activate
while read -r name args; do
  [ -z "$name" ] && continue
  while [ "$(pgrep -fc 'bin/sb3-hlsl train')" -ge 2 ]; do sleep 20; done
  ( /usr/bin/time -v sb3-hlsl train --no-progress --out runs/i23/$name $args > runs/i23/$name.log 2>&1; touch runs/i23/$name.done ) &
  sleep 30
done < "$1"
wait
touch "$1.done"

#!/bin/bash
# SLIM with the safety advantage weighted 0.25 (omega = 1, 1, 0.25), otherwise the 1M overlapped
# sweep's recipe (results/sweep-overlap1m-slim-vs-nr): does the safety critic's normalized advantage
# cost SLIM its coverage against slim_nr? Two trials at a time, one thread each.
cd /work/main
common="--steps 1000000 --variants slim --set skill_input=object_pos,object_quat --set held_start_prob=0.5 --set lift_weight=3 --set overlap_update=true --set advantage_weights=1,1,0.25 --cpus 2 --threads 1 --out runs/sweep-safety-weight1m"
for s in 0,1 2,3 0,1,2,3; do
  echo "=== seeds $s $(date)"
  scripts/netns-run env ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST nice -n 10 .venv/bin/slim sweep $common --seeds $s || echo "rc=$?"
done
echo "=== done $(date)"

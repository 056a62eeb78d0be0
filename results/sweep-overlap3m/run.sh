#!/bin/bash
cd /work/main
common="--steps 3000000 --variants slim,slim_nr --set skill_input=object_pos,object_quat --set held_start_prob=0.5 --set lift_weight=3 --set overlap_update=true --cpus 2 --threads 1 --out runs/sweep-overlap3m"
for s in 0 1 2 0,1,2; do
  echo "=== seeds $s $(date)"
  scripts/netns-run env ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST nice -n 10 .venv/bin/slim sweep $common --seeds $s || echo "rc=$?"
done
echo "=== done $(date)"

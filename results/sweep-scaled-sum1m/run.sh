#!/bin/bash
# SLIM with slim_nr's weighting (--set scaled_reward_sum=true), otherwise the 1M overlapped
# sweep's recipe (results/sweep-overlap1m-slim-vs-nr): is it the per-critic advantage normalization
# or the one value network that puts slim_nr ahead of SLIM? Two trials at a time, one thread each.
cd /work/main
common="--steps 1000000 --variants slim --set skill_input=object_pos,object_quat --set held_start_prob=0.5 --set lift_weight=3 --set overlap_update=true --set scaled_reward_sum=true --cpus 2 --threads 1 --out runs/sweep-scaled-sum1m"
for s in 0,1 2,3 0,1,2,3; do
  echo "=== seeds $s $(date)"
  scripts/netns-run env ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST nice -n 10 .venv/bin/slim sweep $common --seeds $s || echo "rc=$?"
done
echo "=== done $(date)"

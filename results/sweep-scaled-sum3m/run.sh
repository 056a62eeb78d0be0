#!/bin/bash
# scaled_reward_sum's seeds 0-2 resumed from their 1M-step trials (copies of runs/sweep-scaled-sum1m/slim-seed{0,1,2})
# to 3M steps, as results/sweep-overlap3m did for slim and slim_nr. Two trials at a time, one thread each.
cd /work/main
common="--steps 3000000 --variants slim --set skill_input=object_pos,object_quat --set held_start_prob=0.5 --set lift_weight=3 --set overlap_update=true --set scaled_reward_sum=true --cpus 2 --threads 1 --out runs/sweep-scaled-sum3m"
echo "=== seeds 0,1,2 $(date)"
scripts/netns-run env ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST nice -n 10 .venv/bin/slim sweep $common --seeds 0,1,2 || echo "rc=$?"
echo "=== done $(date)"

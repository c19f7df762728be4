#!/bin/sh
# BC (quick preset, 20k steps) on every locomotion dataset that can be generated, 3 seeds x 10 episodes each.
cd /work/main
R=".venv/bin/rediffuser"
for d in halfcheetah-medium-v2 halfcheetah-medium-replay-v2 hopper-medium-v2 hopper-medium-replay-v2 hopper-medium-expert-v2 walker2d-medium-v2 walker2d-medium-replay-v2; do
  env=${d%%-*}
  [ -f ~/.cache/rediffuser/datasets/$d.hdf5 ] || taskset -c 1 $R data generate $d --no-progress || continue
  taskset -c 1 $R train bc --dataset $d --preset quick --out runs/bc/$d --no-progress || continue
  taskset -c 1 $R eval --checkpoint runs/bc/$d --planner bc --env $env --episodes 10 --seeds 0 1 2 --out results/locomotion/bc/$d.json --no-progress --no-plot
done
echo BC DONE

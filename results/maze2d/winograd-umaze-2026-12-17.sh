#!/usr/bin/env bash
# Quality of the Winograd F(4, 5) convolutions (issue 11): the committed umaze evaluations re-run with --conv
# winograd, same shipped checkpoints, seeds and episodes (per-episode random streams), so every episode is paired
# with the direct-convolution file of the same name without "-winograd".
set -e
bash results/maze2d/umaze-variant.sh winograd --conv winograd

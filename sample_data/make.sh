#!/usr/bin/env bash
# Regenerates sample_data/ with phctl itself: the paper's setup (appendix B).
# Subsystem 1: m=1, k=1.2, b=1.7, unforced. Subsystem 2: m=1, k=1.5, b=1.7, sine-forced.
# 100 training and 20 test trajectories of 500 steps at dt = 0.01 from x0 in [-1, 1]^n.
set -euo pipefail
cd "$(dirname "$0")"
S1='spring-mass-damper:m=1,k=1.2,b=1.7'
S2='spring-mass-damper:m=1,k=1.5,b=1.7'
phctl simulate smd1_train.h5 -s "$S1" --trajectories 100 --seed 1
phctl simulate smd1_test.h5 -s "$S1" --trajectories 20 --seed 2
phctl simulate smd2_train.h5 -s "$S2" --trajectories 100 --control sine --seed 3
phctl simulate smd2_test.h5 -s "$S2" --trajectories 20 --control sine --seed 4
phctl chain-coupling 2 coupling.npy
# Composite data: a few trajectories to draw the 4 fitting transitions from, and 20 to test on,
# with a sine force on subsystem 2 only.
phctl simulate composite_train.h5 -s "$S1" -s "$S2" --coupling coupling.npy --trajectories 5 \
    --control sine --control-on 2 --seed 5
phctl simulate composite_test.h5 -s "$S1" -s "$S2" --coupling coupling.npy --trajectories 20 \
    --control sine --control-on 2 --seed 6

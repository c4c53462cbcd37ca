#!/usr/bin/env bash
# The acceptance checks of the paper's setup, through the command line only.
# Usage: examples/paper_experiment.sh [WORK_DIR]   (about 2 minutes on 2 cores)
set -euo pipefail
W=${1:-paper-run}
mkdir -p "$W"
export PHCTL_STORE="$W/store"
S1='spring-mass-damper:m=1,k=1.2,b=1.7'
S2='spring-mass-damper:m=1,k=1.5,b=1.7'
phctl simulate "$W/s1_train.h5" -s "$S1" --seed 11
phctl simulate "$W/s1_test.h5" -s "$S1" --trajectories 20 --seed 12
phctl simulate "$W/s2_train.h5" -s "$S2" --control sine --seed 13
phctl simulate "$W/s2_test.h5" -s "$S2" --trajectories 20 --control sine --seed 14
phctl chain-coupling 2 "$W/C2.npy"
phctl simulate "$W/c_test.h5" -s "$S1" -s "$S2" --coupling "$W/C2.npy" --trajectories 20 --control sine --control-on 2 --seed 15
phctl simulate "$W/c_fit.h5" -s "$S1" -s "$S2" --coupling "$W/C2.npy" --trajectories 5 --control sine --control-on 2 --seed 16
phctl chain-coupling 10 "$W/C10.npy"
phctl simulate "$W/chain_test.h5" -s "9*$S1" -s "$S2" --coupling "$W/C10.npy" --trajectories 20 --steps 2000 \
    --control sine --control-on 10 --seed 17

phctl train --data "$W/s1_train.h5" --test "$W/s1_test.h5" --name sub1 -q
phctl train --data "$W/s2_train.h5" --test "$W/s2_test.h5" --name sub2 -q
phctl compose sub1 sub2 --coupling "$W/C2.npy" --name known >/dev/null
phctl compose $(for i in $(seq 9); do echo sub1; done) sub2 --coupling "$W/C10.npy" --data "$W/chain_test.h5" --name chain >/dev/null

echo "== one-step errors (ratio to the predictor x[t+1] = x[t])"
for pair in "sub1 s1_test" "sub2 s2_test" "known c_test" "chain chain_test"; do
  set -- $pair
  phctl rollout "$1" --data "$W/$2.h5" --json | python -c "
import json, sys; m = json.load(sys.stdin)
print(f\"$1 on $2: one_step_error {m['one_step_error']:.3g} = {m['one_step_error']/m['identity_one_step_error']:.2%} of identity; \"
      f\"rollout_error {m['rollout_error']:.3g} = {m['rollout_error']/m['mean_state_norm']:.2%} of mean state norm; \"
      f\"max_power_violation {m['max_power_violation']:.2g}\")"
done

echo "== C fitted from 4 transitions, 5 draws (entry-wise |C_fit - C_true|)"
for method in rk4 euler; do
  for seed in 0 1 2 3 4; do
    phctl fit-coupling sub1 sub2 --data "$W/c_fit.h5" --seed "$seed" --method "$method" --out "$W/C_${method}_${seed}.npy" >/dev/null 2>&1
  done
  python - "$W" "$method" <<'PY'
import sys, numpy as np
w, method = sys.argv[1], sys.argv[2]
C = np.load(f"{w}/C2.npy")
err = np.stack([np.abs(np.load(f"{w}/C_{method}_{s}.npy") - C) for s in range(5)])
print(f"{method}: largest entry-wise median over draws {np.median(err, axis=0).max():.2e}, largest error in any draw {err.max():.2e}")
PY
done

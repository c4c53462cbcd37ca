#!/usr/bin/env bash
# Parts of different kinds, each learned from its own data alone, wired by name into three
# systems (examples/parts/*.toml), composed with the known gains and with the last gain of
# each fitted from 4 transitions. Writes WORK_DIR/<system>_{known,fitted}.json (rollout
# metrics) and WORK_DIR/<system>_gains.json (the fitted gains).
# Usage: examples/parts.sh [WORK_DIR] [SEED] [STEPS]   (about 4 minutes on 2 cores)
set -euo pipefail
W=${1:-parts-run}; SEED=${2:-0}; STEPS=${3:-20000}
HERE=$(cd "$(dirname "$0")/parts" && pwd)
mkdir -p "$W"
export PHCTL_STORE="$W/store"

train_part() {  # NAME SPEC: simulate the part alone (forced), train a model of its kind on it
  phctl simulate "$W/$1.h5" -s "$2" --control sine --seed "$((SEED * 100 + ${#1}))"
  phctl train --data "$W/$1.h5" --structure-of "$2" --steps "$STEPS" --seed "$SEED" --name "$1" -q >/dev/null
}
train_part duffing1 'duffing:m=1,k=1.2,a=0.5,b=0.3'
train_part linear1 'spring-mass-damper:m=1,k=1.5,b=0.3,law=linear'
train_part motor1 'dc-motor:L=0.5,R=1,K=0.8,J=0.1,b=0.05'
train_part arm1 'pendulum:m=0.3,l=0.5,b=0.02'
train_part loop1 'rlc:L=1,C=0.5,R=0.2'
train_part loop2 'rlc:L=0.8,C=0.4,R=0.1'

for system in chain motor_arm rlc_pair; do
  # The same file: simulate builds each part from its spec, compose uses each part's model.
  phctl simulate "$W/$system.h5" --spec "$HERE/$system.toml" --trajectories 20 --control sine --control-on 1 \
    --seed "$((SEED * 100 + 50))"
  phctl compose --spec "$HERE/$system.toml" --name "$system-known" >/dev/null
  # The last connection's gain unknown: fitted from 4 transitions, everything else held.
  python - "$HERE/$system.toml" "$W/$system-fit.toml" <<'PY'
import sys
text = open(sys.argv[1]).read()
head, sep, last = text.rpartition("gain = ")
open(sys.argv[2], "w").write(head + sep + '"fit"\n')
PY
  phctl fit-coupling --spec "$W/$system-fit.toml" --data "$W/$system.h5" --transitions 4 --seed "$SEED" \
    --name "$system-fitted" >/dev/null
  phctl store show "$system-fitted" 2>/dev/null | python -c "import json, sys; print(json.dumps(json.load(sys.stdin)['provenance']['fitted_gains']))" > "$W/${system}_gains.json"
  for c in known fitted; do
    phctl rollout "$system-$c" --data "$W/$system.h5" --json > "$W/${system}_$c.json"
  done
done
phctl rollout motor_arm-fitted --data "$W/motor_arm.h5" --plot "$W/motor_arm.png" >/dev/null
echo "wrote $W"

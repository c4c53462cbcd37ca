#!/usr/bin/env bash
# same_outputs.sh SRC OUT: run the paper experiment and a dozen further commands with the phctl
# source tree SRC (PYTHONPATH), in the active environment, and write the sha256 of every file
# they made to OUT/files.sha (OUT/demofiles.sha for phctl demo). Run it on two trees (e.g. a
# `git worktree` of the old commit and the new one) and compare: a change that promises the same
# outputs must give the same hashes. About 4 minutes on 2 cores.
set -euo pipefail
SRC=$1; OUT=$2
rm -rf "$OUT"; mkdir -p "$OUT/bin"
printf '#!/bin/sh\nexec python -m phctl "$@"\n' > "$OUT/bin/phctl"; chmod +x "$OUT/bin/phctl"
export PATH="$OUT/bin:$PATH" PYTHONPATH="$SRC" PHCTL_COMPILATION_CACHE=off
cd "$OUT"
bash "$SRC/examples/paper_experiment.sh" W > paper.txt 2> paper.err
export PHCTL_STORE="$OUT/W/store"
phctl train --data W/s2_train.h5 --steps 200 --seeds 0-1 --name ens -q > ens.txt 2>&1
phctl train --data W/s2_train.h5 --steps 200 --seeds 0-1 --vectorize -q > ensv.txt 2>&1
phctl train --data W/s1_train.h5 --steps 200 --x64 -q --dissipation-on all --hamiltonian separable > x64.txt 2>&1
phctl fit-coupling sub1 sub2 --data W/c_fit.h5 --state-dependent --steps 200 -q --name sd > sd.txt 2>&1
phctl fit-coupling sub1 sub2 --data W/c_fit.h5 --chain --out W/Cchain.npz > fitchain.txt 2>&1
phctl rollout known --data W/c_test.h5 --out W/pred.h5 --json > roll.json
phctl bound known --data W/c_test.h5 --json > bound.json
phctl store export known chain sd -o W/bundle.tar > export.txt 2>&1
phctl store ls --json > ls.json
phctl demo --steps 200 -q --store "$OUT/demostore" > demo.txt 2>&1
phctl store ls --json --store "$OUT/demostore" > demols.json
(cd W && find . -type f ! -path './store/locks/*' ! -name '*.lock' | sort | xargs sha256sum) > files.sha
(cd demostore && find . -type f | sort | xargs sha256sum) > demofiles.sha
echo done

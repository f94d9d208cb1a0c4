#!/usr/bin/env bash
# The assembly interval (REASSEMBLE in kernels/multigrid/hierarchy.py) set by sed in a scratch worktree, one process a
# setting and scene set, alternating 4 and 16 (interleaved), then 8 and once a step; the stiff cloth's rest by cap.
cd "$1"; py=.venv/bin/python
set_r() { sed -i "s/^REASSEMBLE = wp.constant([0-9]*)/REASSEMBLE = wp.constant($1)/" kernels/multigrid/hierarchy.py; }
for R in 4 16 4 16 8 1000; do set_r $R; $py "$2/reassemble_trial.py" R$R c32,stiff,sc,c64 2>&1 | grep -v CUDA; done
for R in 4 16 8 6; do set_r $R; $py "$2/stiffcap.py" R$R 2>&1 | grep -v CUDA; done
set_r 4; git diff --stat

#!/usr/bin/env bash
# On the GPU machine, after Warp is staged (see ../shared/gpu): issue 20's GPU targets, in the order they matter.
# Usage: bash benchmarks/gpu_issue20.sh OUT_DIR STEP, STEP one of
#   a  cotton at 512^2 over the sphere, implicit against explicit auto and against
#      Newton's XPBD and VBD (targets: >= 10x explicit, >= 5x Newton at an equal or lower largest strain); then the
#      CUDA compile and CUDA tests
#   b  512^2 cotton with self-collision, both integrators (target: <= 16.7 ms a frame); the mesh membrane's cost
#      against the grid's springs (benchmarks/membrane.py); cotton at 1024^2, implicit against explicit auto (>= 10x)
# Each step runs under its own time limit, so one slow step cannot lose the others' results.
set -u
out=${1:?output folder}
what=${2:?step a or b}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/gpu.txt"
git log -1 --format='%H %s' 2>/dev/null | tee "$out/commit.txt"
case "$what" in
a)
  # The targets first (a machine may be taken back); the CUDA tests after, reusing the compiled kernels.
  timeout 420 python3 -m benchmarks.implicit --device cuda --material cotton --sizes 512 --seconds 0.25 --rounds 2 \
    --drag 1 --settle-frames 60 --newton --json "$out/implicit_cotton_512.jsonl" 2>&1 | tee "$out/implicit_cotton_512.log"
  timeout 150 python3 -m pytest -q -p no:cacheprovider -k "cuda or CUDA" tests/physics tests/test_stability.py \
    tests/test_cuda_compile.py 2>&1 | tee "$out/pytest_cuda.log" | tail -25
  ;;
b)
  timeout 240 python3 -m benchmarks.implicit_fabric --device cuda --sizes 512 --frames 60 --rounds 1 \
    --tolerances 3e-2 --self-collision --json "$out/fabric_512_sc.jsonl" 2>&1 | tee "$out/fabric_512_sc.log"
  timeout 120 python3 -m benchmarks.membrane --device cuda --sizes 256,512 --substeps 20 --frames 12 \
    --json "$out/membrane.jsonl" 2>&1 | tee "$out/membrane.log"
  timeout 240 python3 -m benchmarks.implicit --device cuda --material cotton --sizes 1024 --seconds 0.25 --rounds 1 \
    --drag 1 --settle-frames 30 --json "$out/implicit_cotton_1024.jsonl" 2>&1 | tee "$out/implicit_cotton_1024.log"
  ;;
esac

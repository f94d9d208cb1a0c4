#!/usr/bin/env bash
# On the GPU machine, after Warp is staged (see ../shared/gpu): this session's GPU measurements, in the order
# they matter. Usage: bash benchmarks/gpu_issue11_13.sh OUT_DIR STEP, STEP one of
#   a  self-collision's cost at 256^2, 4096 x 32^2 and per copy, crossings on CUDA (issue 12); the CUDA tests
#   b  the implicit integrator at 256^2 against explicit and Newton (issue 11), strain limiting's cost, the
#      one-GPU sharding overhead (issues 14, 15)
#   c  the implicit integrator at 512^2 and 1024^2 (Newton at 1024^2)
#   d  self-collision at 1024^2; the USD export on/off cases of issue 13
# Each step runs under its own time limit, so one slow step cannot lose the others' results.
set -u
out=${1:?output folder}
what=${2:?step a, b, c or d}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/gpu.txt"
case "$what" in
a)
  timeout 300 python3 -m benchmarks.self_collision --device cuda --out "$out" --sizes 256 --frames 5 --warmup 20 \
    --crossing-frames 150 2>&1 | tee "$out/self_collision.log"
  timeout 150 python3 -m pytest -q -p no:cacheprovider -k "cuda or CUDA" tests/physics tests/test_stability.py \
    tests/test_batch.py tests/test_cuda_compile.py 2>&1 | tee "$out/pytest_cuda.log" | tail -25
  ;;
b)
  timeout 200 python3 -m benchmarks.implicit --device cuda --sizes 256 --seconds 0.5 --rounds 2 --drag 1 \
    --settle-frames 300 --newton --json "$out/implicit_256.jsonl" 2>&1 | tee "$out/implicit_256.log"
  timeout 120 python3 -m benchmarks.strain --device cuda --sizes 256 --seconds 0.5 --rounds 2 \
    --json "$out/strain_256.jsonl" 2>&1 | tee "$out/strain_256.log"
  timeout 150 python3 -m benchmarks.shard --device cuda --copies 4096 --grid 32 --shards 1,2,4 --rounds 3 \
    --out-dir "$out" 2>&1 | tee "$out/shard.log"
  ;;
c)
  timeout 560 python3 -m benchmarks.implicit --device cuda --sizes 512,1024 --seconds 0.25 --rounds 1 --drag 1 \
    --settle-frames 120 --newton --json "$out/implicit_large.jsonl" 2>&1 | tee "$out/implicit_large.log"
  ;;
d)
  timeout 300 python3 -m benchmarks.self_collision --device cuda --out "$out/sc1024" --sizes 1024 --batch 0 \
    --copies "" --crossing-frames 0 --frames 2 --warmup 5 --rounds 1 2>&1 | tee "$out/self_collision_1024.log"
  timeout 150 python3 -m benchmarks.run --device cuda --cases export-off-256,export-256,export-off-256x128,export-256x128 \
    --json "$out/export.jsonl" 2>&1 | tee "$out/export.log"
  ;;
esac

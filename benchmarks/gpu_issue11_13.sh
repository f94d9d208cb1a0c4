#!/usr/bin/env bash
# On the GPU machine, after Warp is staged (see ../shared/gpu): the implicit integrator's targets (issue 11),
# strain limiting's cost, and the USD export on/off cases of issue 13. Usage:
#   bash benchmarks/gpu_issue11_13.sh OUT_DIR small   # 256^2 (with Newton), strain limiting, export cases
#   bash benchmarks/gpu_issue11_13.sh OUT_DIR large   # 512^2 and 1024^2 (with Newton at 1024^2)
#   bash benchmarks/gpu_issue11_13.sh OUT_DIR scale   # sharding overhead on one GPU (issues 14, 15), self-collision (12)
# Each step runs under its own time limit, so one slow step cannot lose the others' results.
set -u
out=${1:?output folder}
what=${2:-small}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/gpu.txt"
if [ "$what" = small ]; then
  timeout 240 python3 -m benchmarks.implicit --device cuda --sizes 256 --seconds 0.5 --rounds 2 --drag 1 \
    --settle-frames 300 --newton --json "$out/implicit_256.jsonl" 2>&1 | tee "$out/implicit_256.log"
  timeout 150 python3 -m benchmarks.strain --device cuda --sizes 256 --seconds 0.5 --rounds 2 \
    --json "$out/strain_256.jsonl" 2>&1 | tee "$out/strain_256.log"
  timeout 150 python3 -m benchmarks.run --device cuda --cases export-off-256,export-256,export-off-256x128,export-256x128 \
    --json "$out/export.jsonl" 2>&1 | tee "$out/export.log"
elif [ "$what" = scale ]; then
  timeout 300 python3 -m benchmarks.shard --device cuda --copies 4096 --grid 32 --shards 1,2,4 --rounds 3 \
    --out-dir "$out" 2>&1 | tee "$out/shard.log"
  [ -f benchmarks/self_collision.py ] && timeout 280 python3 -m benchmarks.self_collision --device cuda --out "$out" \
    2>&1 | tee "$out/self_collision.log"
else
  timeout 560 python3 -m benchmarks.implicit --device cuda --sizes 512,1024 --seconds 0.5 --rounds 1 --drag 1 \
    --settle-frames 240 --newton --json "$out/implicit_large.jsonl" 2>&1 | tee "$out/implicit_large.log"
fi

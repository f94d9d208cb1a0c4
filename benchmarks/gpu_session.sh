#!/usr/bin/env bash
# On the GPU machine, after Warp is staged (see ../shared/gpu): the CUDA tests, then the full benchmark.
# Usage: bash benchmarks/gpu_session.sh OUT_DIR
set -u
out=${1:?output folder}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/gpu.txt"
python3 -m pytest -q -p no:cacheprovider tests/physics tests/test_stability.py 2>&1 | tee "$out/pytest_cuda.log" | tail -25
python3 -m benchmarks.run --device cuda --json "$out/bench_cuda.jsonl" 2>&1 | tee "$out/bench_cuda.log"

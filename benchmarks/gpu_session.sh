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
# Determinism on CUDA: the same scene in two processes must write byte-identical files.
tmp=$(mktemp -d)
printf '[simulation]\nframes = 30\ndeterministic = true\n[[cloth]]\nname = "c"\nresolution = [24, 24]\npin = "top-corners"\n[batch]\ncount = 64\n[[sphere]]\ncenter = [0.0, 0.5, 0.0]\nradius = 0.3\n[[plane]]\n' > "$tmp/d.toml"
for k in 1 2; do python3 -m cloth_warp run "$tmp/d.toml" --out "$tmp/run$k.usdc" --device cuda:0 --quiet; done
cmp "$tmp/run1.usdc" "$tmp/run2.usdc" && echo "cuda determinism: identical bytes" | tee -a "$out/bench_cuda.log" \
  || echo "cuda determinism: FILES DIFFER" | tee -a "$out/bench_cuda.log"
# The per-spring atomic path (the reference's design, our only non-deterministic one) and the gather path
# on the cases where the auto choice is another: what determinism and the fused designs cost or gain.
python3 -m benchmarks.run --device cuda --method atomic --cases single-32,single-128,single-1024,batch-4096x32,batch-256x128 \
  --json "$out/bench_cuda_atomic.jsonl" 2>&1 | tee -a "$out/bench_cuda.log"
python3 -m benchmarks.run --device cuda --method gather --cases single-32,batch-4096x32 \
  --json "$out/bench_cuda_gather.jsonl" 2>&1 | tee -a "$out/bench_cuda.log"

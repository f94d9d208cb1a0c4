#!/usr/bin/env bash
# On the GPU machine, after Warp is staged (see ../shared/gpu): the full benchmark, the CUDA tests, a CUDA
# determinism check and the per-method comparisons, each under its own time limit so that one slow step
# cannot lose the others' results. Usage: bash benchmarks/gpu_session.sh OUT_DIR
set -u
out=${1:?output folder}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/gpu.txt"
# The benchmark first: importing Warp's reference clears the kernel cache, the tests then reuse ours.
timeout 330 python3 -m benchmarks.run --device cuda --json "$out/bench_cuda.jsonl" 2>&1 | tee "$out/bench_cuda.log"
timeout 100 python3 -m pytest -q -p no:cacheprovider -k cuda tests/physics tests/test_stability.py tests/test_batch.py \
  2>&1 | tee "$out/pytest_cuda.log" | tail -25
# Determinism on CUDA: the same scene in two processes must write byte-identical files.
tmp=$(mktemp -d)
printf '[simulation]\nframes = 30\ndeterministic = true\n[[cloth]]\nname = "c"\nresolution = [24, 24]\npin = "top-corners"\n[batch]\ncount = 64\n[[sphere]]\ncenter = [0.0, 0.5, 0.0]\nradius = 0.3\n[[plane]]\n' > "$tmp/d.toml"
for k in 1 2; do timeout 30 python3 -m cloth_warp run "$tmp/d.toml" --out "$tmp/run$k.usdc" --device cuda:0 --quiet; done
cmp "$tmp/run1.usdc" "$tmp/run2.usdc" && echo "cuda determinism: identical bytes" | tee -a "$out/bench_cuda.log" \
  || echo "cuda determinism: FILES DIFFER" | tee -a "$out/bench_cuda.log"
# The per-spring atomic path (the reference's design) and the plain gather path where auto picks another:
# what the fused designs gain.
timeout 60 python3 -m benchmarks.run --device cuda --method atomic --cases single-128,single-1024,batch-4096x32 \
  --rounds 3 --json "$out/bench_cuda_atomic.jsonl" 2>&1 | tee -a "$out/bench_cuda.log"
timeout 40 python3 -m benchmarks.run --device cuda --method gather --cases single-32,batch-4096x32 \
  --rounds 3 --json "$out/bench_cuda_gather.jsonl" 2>&1 | tee -a "$out/bench_cuda.log"

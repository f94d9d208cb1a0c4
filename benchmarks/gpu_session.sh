#!/usr/bin/env bash
# On the GPU machine, after Warp is staged (see ../shared/gpu). Usage:
#   bash benchmarks/gpu_session.sh OUT_DIR bench   # the full benchmark
#   bash benchmarks/gpu_session.sh OUT_DIR checks  # CUDA tests, determinism, per-method comparisons
# Each step runs under its own time limit, so one slow step cannot lose the others' results.
set -u
out=${1:?output folder}
what=${2:-bench}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/gpu.txt"
if [ "$what" = bench ]; then
  # The benchmark first: the tests after it then reuse its compiled kernels.
  timeout 330 python3 -m benchmarks.run --device cuda --json "$out/bench_cuda.jsonl" 2>&1 | tee "$out/bench_cuda.log"
  exit 0
fi
if [ "$what" = rerun ]; then
  timeout 120 python3 -m benchmarks.run --device cuda --cases render,single-32,single-64,single-128,export-off-256,export-256 \
    --json "$out/bench_cuda_rerun.jsonl" 2>&1 | tee "$out/bench_cuda_rerun.log"
fi
timeout 150 python3 -m pytest -q -p no:cacheprovider -k cuda tests/physics tests/test_stability.py tests/test_batch.py \
  2>&1 | tee "$out/pytest_cuda.log" | tail -25
# Determinism on CUDA: the same scene in two processes must write byte-identical files.
tmp=$(mktemp -d)
printf '[simulation]\nframes = 30\ndeterministic = true\n[[cloth]]\nname = "c"\nresolution = [24, 24]\npin = "top-corners"\n[batch]\ncount = 64\n[[sphere]]\ncenter = [0.0, 0.5, 0.0]\nradius = 0.3\n[[plane]]\n' > "$tmp/d.toml"
for k in 1 2; do timeout 30 python3 -m cloth_warp run "$tmp/d.toml" --out "$tmp/run$k.usdc" --device cuda:0 --quiet; done
cmp "$tmp/run1.usdc" "$tmp/run2.usdc" && echo "cuda determinism: identical bytes" | tee -a "$out/checks.log" \
  || echo "cuda determinism: FILES DIFFER" | tee -a "$out/checks.log"
# Every method where auto picks another: the per-spring atomic path (the reference's design), one gather
# launch a substep, so the README's choice of method per size rests on measurements.
timeout 60 python3 -m benchmarks.run --device cuda --method atomic --cases single-128,single-1024,batch-4096x32 \
  --rounds 3 --json "$out/bench_cuda_atomic.jsonl" 2>&1 | tee -a "$out/checks.log"
timeout 90 python3 -m benchmarks.run --device cuda --method gather \
  --cases single-32,single-64,single-128,single-256,single-512,single-1024,batch-4096x32,batch-256x128,collide-256x128 \
  --rounds 3 --json "$out/bench_cuda_gather.jsonl" 2>&1 | tee -a "$out/checks.log"

#!/bin/bash
# Device call of 2026-12-17, issue 9, after gpu_call_2026-12-16c.sh ran on an H200 (about 4 minutes):
#  1. seg1's closed-loop torques on the GPU, for the float64 check on a host with osqp
#     (python -m eval.bench --check-closed-loop 'cl_*.npz');
#  2. the RL env with seg1 and the MJX solver lever (the fastest combination measured so far);
#  3. --xla_gpu_triton_gemm_any off for the full controller (its row timed out in 16c).
# Usage (on the device, in the source tree): bash docs/perf/gpu_call_2026-12-17.sh
nvidia-smi -L; date -u
B="python -m eval.bench --batches 4096 --ticks 50 --repeats 5"
mkdir -p $OUT/cl
timeout ${C1_S:-90} python -m eval.bench --batches 1 --stages physics --dump-closed-loop $OUT/cl/cl.npz \
  --closed-loop-variants default+seg1 --variants default+seg1 --out $OUT/bench_g1_cl.json 2>&1 | tail -4
date -u
timeout ${C2_S:-100} $B --stages physics,env_high --variants default+seg1 --mjx-iterations 1 --mjx-ls-iterations 3 \
  --out $OUT/bench_g2_env_mjx1.json 2>&1 | tail -6
date -u
XLA_FLAGS=--xla_gpu_triton_gemm_any=false timeout ${C3_S:-60} $B --stages physics,full --variants default+seg1 \
  --out $OUT/bench_g3_notriton.json 2>&1 | tail -6
ls -la $OUT $OUT/cl; date -u

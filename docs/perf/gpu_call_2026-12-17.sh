#!/bin/bash
# Device call prepared on 2026-12-17 for issue 9, after gpu_call_2026-12-16c.sh ran on an H200 (about 6 minutes):
#  1. --xla_gpu_triton_gemm_any off, then on, for the full controller with seg1 (16c's row timed out);
#  2. seg1's closed-loop torques on the GPU, for the float64 check on a host with osqp
#     (python -m eval.bench --check-closed-loop 'cl_*.npz');
#  3. the RL env with seg1 at the default solver (on an H100, the card: the target row);
#  4. the RL env with seg1 and the MJX solver lever (the fastest combination measured so far).
# The Triton rows come first (reordered in the second session of 2026-12-17): they are the one lever without
# a full-controller figure, and each step writes its JSON under $OUT as soon as it ends, so a call cut short
# keeps the steps before the cut. Timeouts: C4_S, C5_S (Triton off / on), C2_S, C1_S, C3_S (seconds).
# Usage (on the device, in the source tree): bash docs/perf/gpu_call_2026-12-17.sh
nvidia-smi -L; date -u
B="python -m eval.bench --batches 4096 --ticks 50 --repeats 5"
XLA_FLAGS=--xla_gpu_triton_gemm_any=false timeout ${C4_S:-60} $B --stages physics,full --variants default+seg1 \
  --out $OUT/bench_g4_notriton.json 2>&1 | tail -4
timeout ${C5_S:-60} $B --stages physics,full --variants default+seg1 --out $OUT/bench_g5_triton.json 2>&1 | tail -4
date -u
mkdir -p $OUT/cl
timeout ${C2_S:-90} python -m eval.bench --batches 1 --stages physics --dump-closed-loop $OUT/cl/cl.npz \
  --closed-loop-variants default+seg1 --variants default+seg1 --out $OUT/bench_g2_cl.json 2>&1 | tail -4
date -u
timeout ${C1_S:-90} $B --stages physics,env_high --variants default+seg1 --out $OUT/bench_g1_env_seg1.json 2>&1 | tail -5
date -u
timeout ${C3_S:-100} $B --stages physics,env_high --variants default+seg1 --mjx-iterations 1 --mjx-ls-iterations 3 \
  --out $OUT/bench_g3_env_mjx1.json 2>&1 | tail -5
ls -la $OUT $OUT/cl; date -u

#!/bin/bash
# Device call of 2026-12-16 (second session), issue 9, every lever left unmeasured, at 4096 envs:
#  1. Pallas as the GPU default and the lever of one adaptive-rho segment a tick (seg1: one reduced operator a
#     tick instead of two; CPU closed-loop accuracy kept, docs/PERF.md), with and without plan0, on physics,
#     the split physics step, the full controller (profiled) and the RL env;
#  2. buffer donation off; 3. --xla_gpu_triton_gemm_any off; 4. the MJX solver lever (1 Newton / 3 line search).
# Usage (on the device, in the source tree): bash docs/perf/gpu_call_2026-12-16b.sh
nvidia-smi -L; date -u
B="python -m eval.bench --batches 4096 --ticks 50 --repeats 5"
timeout ${B1_S:-290} $B --stages physics,physics_split,full,env_high --variants default,default+seg1,default+seg1+plan0 \
  --profile /tmp/prof --out $OUT/bench_e1.json 2>&1 | tail -24
date -u
timeout ${B2_S:-70} $B --stages physics,full --variants default+seg1 --no-donate --out $OUT/bench_e2_nodonate.json 2>&1 | tail -6
date -u
XLA_FLAGS=--xla_gpu_triton_gemm_any=false timeout ${B3_S:-80} $B --stages physics,full --variants default+seg1 \
  --out $OUT/bench_e3_notriton.json 2>&1 | tail -6
date -u
timeout ${B4_S:-110} $B --stages physics,full,env_high --variants default+seg1 --mjx-iterations 1 --mjx-ls-iterations 3 \
  --out $OUT/bench_e4_mjx1.json 2>&1 | tail -8
ls -la $OUT; date -u

#!/bin/bash
# Device call of 2026-12-16 (second session), issue 9, the levers left unmeasured, at 4096 envs (about 6 minutes):
#  1. $VARIANTS (default: default = Pallas on a GPU, and default+seg1 = one adaptive-rho segment a tick) on physics,
#     the split physics step, the full controller (profiled) and the RL env; 2. the MJX solver lever on seg1;
#  3. buffer donation off; 4. --xla_gpu_triton_gemm_any off.
# Usage (on the device, in the source tree): bash docs/perf/gpu_call_2026-12-16c.sh
# With more device time, plan0 too: VARIANTS=default,default+seg1,default+seg1+plan0 B1_S=290 bash ...
nvidia-smi -L; date -u
B="python -m eval.bench --batches 4096 --ticks 50 --repeats 5"
timeout ${B1_S:-230} $B --stages physics,physics_split,full,env_high --variants ${VARIANTS:-default,default+seg1} \
  --profile /tmp/prof --out $OUT/bench_f1.json 2>&1 | tail -20
date -u
timeout ${B2_S:-75} $B --stages physics,full --variants default+seg1 --mjx-iterations 1 --mjx-ls-iterations 3 \
  --out $OUT/bench_f2_mjx1.json 2>&1 | tail -6
date -u
timeout ${B3_S:-50} $B --stages physics,full --variants default+seg1 --no-donate --out $OUT/bench_f3_nodonate.json 2>&1 | tail -6
date -u
XLA_FLAGS=--xla_gpu_triton_gemm_any=false timeout ${B4_S:-50} $B --stages physics,full --variants default+seg1 \
  --out $OUT/bench_f4_notriton.json 2>&1 | tail -6
ls -la $OUT; date -u

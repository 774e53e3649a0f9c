#!/bin/bash
# gpu_call_2026-12-17.sh reordered (second session of 2026-12-17), for a call with little device time
# left: the Triton rows first (the one lever of issue 9 without a full-controller figure), then seg1's
# closed-loop torques, then the RL env rows. Each step writes its JSON under $OUT as soon as it ends, so
# a call cut short keeps the steps before the cut.
# Usage (on the device, in the source tree): bash docs/perf/gpu_call_2026-12-17b.sh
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

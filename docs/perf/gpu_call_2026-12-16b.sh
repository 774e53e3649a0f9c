#!/bin/bash
# Device call of 2026-12-16 (second session), issue 9: Pallas as the GPU default and the new lever of one
# adaptive-rho segment a tick (seg1: one reduced operator per tick instead of two; CPU closed-loop accuracy
# kept, docs/PERF.md), on physics, the full controller (profiled) and the RL env at 4096 envs; then PPO end
# to end; then the MJX solver lever (1 Newton / 3 line-search iterations) on top.
# Usage (on the device, in the source tree): bash docs/perf/gpu_call_2026-12-16b.sh
nvidia-smi -L; date -u
timeout ${B1_S:-300} python -m eval.bench --batches 4096 --ticks 50 --repeats 5 --stages physics,full,env_high \
  --variants default,default+seg1,default+seg1+plan0 --profile /tmp/prof --out $OUT/bench_e1.json 2>&1 | tail -24
date -u
timeout ${B2_S:-130} python -m eval.bench --batches 4096 --ticks 50 --repeats 3 --stages physics,ppo \
  --variants default,default+seg1 --out $OUT/bench_e2.json 2>&1 | tail -10
date -u
timeout ${B3_S:-110} python -m eval.bench --batches 4096 --ticks 50 --repeats 5 --stages physics,full,env_high \
  --variants default+seg1 --mjx-iterations 1 --mjx-ls-iterations 3 --out $OUT/bench_e3.json 2>&1 | tail -10
ls -la $OUT; date -u

#!/bin/bash
# Device call of 2026-12-16, issue 9: with Pallas now the GPU default (WbcConfig.matvec "auto"), one bench of
# physics, the full controller, the RL env (both modes) and PPO end to end at 4096 envs; then the MJX solver
# lever (1 Newton iteration, 3 line-search iterations) on physics and the full controller.
# Usage (on the device, in the source tree): bash docs/perf/gpu_call_2026-12-16.sh
nvidia-smi -L; date -u
timeout ${B1_S:-330} python -m eval.bench --batches 4096 --ticks 50 --repeats 5 --stages physics,full,env_high,env_low,ppo \
  --variants default,default+plan0 --out $OUT/bench_d1.json 2>&1 | tail -30
date -u
timeout ${B2_S:-150} python -m eval.bench --batches 4096 --ticks 50 --repeats 5 --stages physics,full,env_high \
  --variants default --mjx-iterations 1 --mjx-ls-iterations 3 --out $OUT/bench_d2.json 2>&1 | tail -12
ls -la $OUT; date -u

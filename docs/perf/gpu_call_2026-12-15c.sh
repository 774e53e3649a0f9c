#!/bin/bash
# Device call of 2026-12-15 (third session), issue 9: the legacy "before" profile, Pallas and plan0 on the
# full stage with their closed-loop dumps, then the RL env and PPO stages with Pallas (with and without plan0).
# Usage (on the device, in the source tree): bash docs/perf/gpu_call_2026-12-15c.sh
nvidia-smi -L; date -u
mkdir -p $OUT/cl
timeout ${B1_S:-320} python -m eval.bench --batches 4096 --ticks 50 --repeats 5 --stages physics,full \
  --variants legacy,default,default+plan0,default+pallas,default+pallas+plan0 --profile /tmp/prof \
  --dump-closed-loop $OUT/cl/cl.npz --closed-loop-variants default+pallas,default+pallas+plan0 \
  --out $OUT/bench_c1.json 2>&1 | tail -40
(cd /tmp && tar -cf $OUT/prof.tar --exclude='*.pb*' --exclude='*.xplane*' prof) 2>/dev/null; date -u
timeout ${B2_S:-240} python -m eval.bench --batches 4096 --ticks 50 --repeats 5 --stages physics,env_high,ppo \
  --variants default+pallas,default+pallas+plan0 --out $OUT/bench_c2.json 2>&1 | tail -20
# MJX solver lever: one Newton iteration (the differentiable setting), 3 line-search iterations, physics too
timeout ${B3_S:-100} python -m eval.bench --batches 4096 --ticks 50 --repeats 5 --stages physics,full \
  --variants default+pallas --mjx-iterations 1 --mjx-ls-iterations 3 --out $OUT/bench_c3.json 2>&1 | tail -8
ls -la $OUT $OUT/cl; date -u

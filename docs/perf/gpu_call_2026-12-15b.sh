#!/bin/bash
# One device call of 2026-12-15 (second session): the 16 M-step forward run with the widened r_pi,
# its held-out comparison, then the WBC before/after profile and the Pallas closed-loop dump.
# Usage (on the device, in the source tree): bash docs/perf/gpu_call_2026-12-15b.sh RUN_NAME [train flags...]
name=${1:-runA}; shift
nvidia-smi -L; date -u
timeout ${TRAIN_S:-420} python -m train.ppo --envs 4096 --task forward --mode high --timesteps 16000000 --seed 0 \
  --out /tmp/$name --no-progress "$@" > /tmp/$name.train.log 2>&1
echo "train rc $?"; cp /tmp/$name.train.log /tmp/$name/train.log; tail -4 /tmp/$name.train.log
timeout ${CMP_S:-100} python -m eval.compare --policy /tmp/$name/policy.npz --episodes 64 --out /tmp/$name/compare 2>&1 | tail -12
tar -cf $OUT/$name.tar -C /tmp --exclude=checkpoints $name; tar -cf $OUT/${name}_ckpt.tar -C /tmp $name/checkpoints 2>/dev/null
ls -la $OUT; date -u
if [ -n "$BENCH" ]; then
  mkdir -p $OUT/cl
  timeout ${BENCH_S:-170} python -m eval.bench --batches 4096 --ticks 50 --repeats 5 --stages physics,full \
    --variants $BENCH --profile /tmp/prof --dump-closed-loop $OUT/cl/cl.npz --closed-loop-variants default+pallas \
    --out $OUT/bench_b.json 2>&1 | tail -30
fi
date -u

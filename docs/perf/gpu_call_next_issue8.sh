#!/bin/bash
# Next device call for issue 8 (prepared 2026-12-15, not yet run): the 16 M-step forward run with longer
# unrolls per env (32 steps of each env per update instead of 8) or, separately, with an entropy bonus, each
# followed by its 64-episode held-out comparison. See README "Training results" for why.
# Usage (on the device, in the source tree): VARIANT=shape|entropy bash docs/perf/gpu_call_next_issue8.sh
nvidia-smi -L; date -u
case ${VARIANT:-shape} in
  shape) flags="--envs 1024 --unroll-length 32" ;;   # 32768 samples/update as before: 32 steps of each env (4096 envs: 8)
  entropy) flags="--envs 4096 --entropy-cost 0.01" ;;
esac
name=run_${VARIANT:-shape}
timeout ${TRAIN_S:-440} python -m train.ppo --task forward --mode high --timesteps 16000000 --seed 0 $flags \
  --out /tmp/$name --no-progress > /tmp/$name.train.log 2>&1
echo "train rc $?"; cp /tmp/$name.train.log /tmp/$name/train.log; tail -3 /tmp/$name.train.log
timeout ${CMP_S:-100} python -m eval.compare --policy /tmp/$name/policy.npz --episodes 64 --out /tmp/$name/compare 2>&1 | tail -10
tar -cf $OUT/$name.tar -C /tmp --exclude=checkpoints $name; ls -la $OUT; date -u

#!/usr/bin/env bash
# GPU call 1: testbed bench (latency, train-step cost K = 1/4/16), then the Kinetix probe (resumable).
source experiments/gpu/setup.sh
mkdir -p $OUT/bench
timeout 230 python3 -m acnet_jax.bench --preset testbed --run-dir runs/testbed --out $OUT/bench --envs 256 --reps 30 2>&1 | grep -v Warning | tail -40
timeout 320 python3 -m acnet_jax.kinetix --preset probe --run-dir runs/kx_probe --out $OUT/kx_probe --stage all --xla-cache runs/xla_cache > $OUT/kx_probe.log 2>&1
echo "kinetix probe rc=$?"; tail -40 $OUT/kx_probe.log
[ -d $OUT/kx_probe ] && tar czf $OUT/kx_probe.tgz -C $OUT kx_probe && rm -rf $OUT/kx_probe
ls -la $OUT

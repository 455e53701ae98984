#!/usr/bin/env bash
# GPU: the Kinetix probe preset (every stage at full shapes, minimal budgets) -> throughputs for budgeting.
source experiments/gpu/setup.sh
timeout ${PROBE_TIMEOUT:-540} python3 -m acnet_jax.kinetix --preset probe --run-dir runs/kx_probe --out $OUT/kx_probe --stage all --xla-cache runs/xla_cache > $OUT/kx_probe.log 2>&1
echo "kinetix probe rc=$?"; grep -v -i warn $OUT/kx_probe.log | tail -45
[ -d $OUT/kx_probe ] && tar czf $OUT/kx_probe.tgz -C $OUT kx_probe && rm -rf $OUT/kx_probe
ls -la $OUT

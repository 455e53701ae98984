#!/usr/bin/env bash
# Session 73: the tiny pipeline, every stage in one command, four times from nothing with compile_ahead
# alternating (true, false, true, false), on 2 CPU devices as the test suite runs it. Run from the repo root:
#   bash experiments/results/kinetix/compile_ahead_s73/ab_cpu.sh [OUT_DIR]
out=${1:-/tmp/compile_ahead_ab}
i=0
for v in true false true false; do
  i=$((i+1)); d=$out/r$i-$v; rm -rf "$d"; mkdir -p "$d"
  /usr/bin/time -f "%e s wall" env ACNET_COMMIT=$(git rev-parse --short HEAD) JAX_PLATFORMS=cpu \
    XLA_FLAGS=--xla_force_host_platform_device_count=2 \
    .venv/bin/python -m acnet_jax.kinetix --preset tiny --run-dir "$d/run" --out "$d/out" --stage all \
    --set compile_ahead=$v > "$d/log.txt" 2>&1
  echo "$i $v rc=$? $(tail -1 "$d/log.txt")" >> "$out/summary.txt"
done

#!/usr/bin/env bash
# GPU: wait up to $1 seconds for the background Kinetix run (kinetix_full.sh) to finish, then copy its log and
# outputs (experiments/results/kinetix layout) to $OUT as one tarball; the run dir's experts.npz too.
limit=${1:-540}; t=0
while [ ! -f runs/kinetix.rc ] && [ $t -lt $limit ]; do sleep 10; t=$((t + 10)); done
grep -v -i "warn" runs/kinetix.log | tail -n ${TAIL:-25}
[ -f runs/kinetix.rc ] && echo "pipeline finished rc=$(cat runs/kinetix.rc)" || echo "pipeline still running after ${t}s"
cp runs/kinetix.log runs/kinetix_out/kinetix.log 2>/dev/null
tar czf $OUT/kinetix_out.tgz -C runs kinetix_out
[ -f runs/kinetix/experts.npz ] && cp runs/kinetix/experts.npz $OUT/
nvidia-smi --query-gpu=memory.used,utilization.gpu --format=csv,noheader
ls -la $OUT

#!/usr/bin/env bash
# GPU: wait up to $1 seconds for the background Kinetix run (kinetix_full.sh) to finish; its log and outputs
# (KX_OUT, default runs/kinetix_out) go to $OUT as one tarball, refreshed every minute so a call cut short
# still brings back the last snapshot; the experts this run trained too (runs/kinetix/experts/, ~1 MB a level).
limit=${1:-540}; t=0
out=${KX_OUT:-runs/kinetix_out}
# the experts this run trained (carried ones are already at home): back as experts.tgz, in every snapshot
new_experts() { (cd runs/kinetix 2>/dev/null && find experts -name '*.npz' -newer ../kinetix.pid 2>/dev/null); }
# KX_CKPT=1: also a small level group's policy checkpoints, each file as $OUT/<group dir>.<name>.ckpt (a returned
# file is at most 16 MiB: one full-size level's are 2.8-8.6 MB, base24_opt.ckpt 17 MB), to be carried to a fresh
# machine that then only sweeps (experiments/results/kinetix/finishing.md). base24_opt.ckpt only while
# base.ckpt, its one reader, is missing.
ckpts() {
  [ "${KX_CKPT:-0}" = 1 ] || return 0
  for f in runs/kinetix/group_*/*.ckpt; do  # complete files only: checkpoint.save renames a hidden temp file
    [ -f "$f" ] || continue
    d=$(dirname "$f"); n=$(basename "$f")
    # the running pipeline's group only (a file of it written since its start): $OUT takes 8 files, and an
    # earlier level's on a warm machine would crowd out this one's outputs
    [ -n "$(find "$d" -newer runs/kinetix.pid -print -quit)" ] || continue
    [ "$n" = base24_opt.ckpt ] && [ -f "$d/base.ckpt" ] && { rm -f "$OUT/$(basename "$d").$n"; continue; }
    if [ "$(stat -c %s "$f")" -le $((16 * 1024 * 1024)) ]; then cp -u "$f" "$OUT/$(basename "$d").$n"  # -u: once per file
    else echo "watch: $f is over the 16 MiB a returned file may be: not returned"; fi
  done
}
snap() {
  ckpts
  cp runs/kinetix.log "$out"/kinetix.log 2>/dev/null; tar czf $OUT/kinetix_out.tgz -C "$(dirname "$out")" "$(basename "$out")"
  e=$(new_experts); [ -n "$e" ] && tar czf $OUT/experts.tgz -C runs/kinetix $e
  # the run dir but its checkpoints and experts (kB: data.json, the finished sweep cells with their policies'
  # fingerprint): with the experts, what a fresh machine resumes from if this one is taken back
  # (experiments/results/kinetix/finishing.md)
  tar czf $OUT/state.tgz -C runs --exclude='*.ckpt' --exclude=kinetix/experts kinetix 2>/dev/null
}
while [ ! -f runs/kinetix.rc ] && [ $t -lt $limit ]; do
  sleep 10; t=$((t + 10)); [ $((t % 60)) -eq 0 ] && snap
done
snap
# The compilation cache, oldest entries first up to 13 MiB (the carried ones, then data, policies and the sweep's
# programs in order of first use; the whole cache outgrows the 64 MiB a call carries): carry it back as
# runs/xla_cache.tgz to skip those compiles on a fresh machine of the same GPU kind (kinetix_full.sh unpacks it).
if [ -d runs/xla_cache ]; then
  (cd runs && find xla_cache -type f -printf '%T@ %s %p\n' | sort -n \
     | awk -v cap=$((13 * 1024 * 1024)) '{ s += $2; if (s <= cap) print $3 }') > /tmp/xla_cache.list
  tar czf $OUT/xla_cache.tgz -C runs -T /tmp/xla_cache.list
fi
grep -v -i "warn" runs/kinetix.log | tail -n ${TAIL:-25}
[ -f runs/kinetix.rc ] && echo "pipeline finished rc=$(cat runs/kinetix.rc)" || echo "pipeline still running after ${t}s"
nvidia-smi --query-gpu=memory.used,utilization.gpu --format=csv,noheader
ls -la $OUT

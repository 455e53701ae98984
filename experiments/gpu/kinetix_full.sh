#!/usr/bin/env bash
# GPU: the Kinetix benchmark (`--preset full`, every stage) started in the background so it can outlive one
# 10-minute device call; follow it with experiments/gpu/watch.sh, which also brings the outputs back.
#   ACNET_COMMIT=$(git rev-parse --short HEAD) bash experiments/gpu/kinetix_full.sh [--set name=value ...]
# A level group (experts, data, policies and sweep on some levels; merge the groups with --merge):
#   KX_OUT=runs/kinetix_g0 ... kinetix_full.sh --set subset=grasp_easy,hard_lunar_lander --deadline-s 440
# The four substitute levels, screened first (experts for every candidate, the best solved chosen):
#   KX_OUT=runs/kinetix_g2 ... kinetix_full.sh --screen-substitutes --deadline-s 470
# (KX_PRESET=tiny for a dry run of the mechanics)
source experiments/gpu/setup.sh
# One pipeline at a time: a call repeated while the last one still runs only watches it.
if [ -f runs/kinetix.pid ] && kill -0 "$(cat runs/kinetix.pid)" 2>/dev/null; then
  echo "kinetix pipeline already running (pid $(cat runs/kinetix.pid)): not starting another"; exit 0
fi
out=${KX_OUT:-runs/kinetix_out}
mkdir -p "$out"
rm -f runs/kinetix.rc
[ -f runs/xla_cache.tgz ] && [ ! -d runs/xla_cache ] && tar xzf runs/xla_cache.tgz -C runs  # see watch.sh
export PYTHONUNBUFFERED=1 ACNET_COMMIT
setsid nohup bash -c "python3 -m acnet_jax.kinetix --preset ${KX_PRESET:-full} --run-dir runs/kinetix --out $out \
  --stage all --xla-cache runs/xla_cache $* > runs/kinetix.log 2>&1; echo \$? > runs/kinetix.rc" \
  < /dev/null > /dev/null 2>&1 &
echo $! > runs/kinetix.pid
echo "started kinetix pipeline (pid $!), outputs in $out"

#!/usr/bin/env bash
# GPU: does XLA's deterministic mode change what a Kinetix level does? Session 61 (H200) trained
# h17_unicycle's experts under XLA_FLAGS=--xla_gpu_deterministic_ops=true: both seeds 0.00 there, in
# training and in the stage's evaluation, while the same seeds under the default flags solve 1.00 (sessions
# 40 and 61), and the flagged run's seed 0 solves .508 on a CPU
# (experiments/results/kinetix_determinism_gpu/deterministic_ops_s61/). This probes one known-good expert
# (h17_unicycle, 4 seeds, default flags) under three flag sets, in three processes on one GPU: the default,
# deterministic ops, and deterministic ops with XLA's scatter rewrite off (the suspect: jax2d's engine
# scatter-adds impulses over contact index pairs, which repeat).
#   carry [".whl", "runs/s61_def4"]   runs/s61_def4/experts/h17_unicycle.npz (from session 61's experts.tgz)
#   carry [".whl"]                    without it: trained here first (~2 min, default flags)
#   bash experiments/gpu/det_physics.sh      -> $OUT/det_physics/{default,det,det_noscatter}.md, summary.txt
source experiments/gpu/setup.sh
run=${DET_RUN:-runs/s61_def4}
mkdir -p $OUT/det_physics
if [ ! -f $run/experts/h17_unicycle.npz ]; then
  echo "$run/experts/h17_unicycle.npz not carried: training it here under the default flags"
  XLA_FLAGS= python3 -m acnet_jax.kinetix --preset full --run-dir $run --out $OUT/det_physics/experts \
    --stage experts --set subset=h17_unicycle ppo_seeds=4 > $OUT/det_physics/experts.log 2>&1 \
    || { echo "experts failed"; tail -20 $OUT/det_physics/experts.log; exit 1; }
fi
probe() {  # name, XLA_FLAGS
  local t=$SECONDS
  XLA_FLAGS="$2" python3 -m experiments.expert_probe h17_unicycle --run-dir $run --set ppo_seeds=4 \
    --episodes ${DET_EPISODES:-512} --out $OUT/det_physics/$1.md > $OUT/det_physics/$1.log 2>&1 \
    || { echo "$1 failed"; tail -20 $OUT/det_physics/$1.log; return 1; }
  echo "$1 (XLA_FLAGS='$2'): $((SECONDS - t)) s"
}
probe default "" && probe det "--xla_gpu_deterministic_ops=true" || exit 1
# the third may fail alone (an XLA without that flag refuses it by name, in its log)
probe det_noscatter "--xla_gpu_deterministic_ops=true --xla_gpu_enable_scatter_determinism_expander=false"
# each report's outcome table: success, died, timed out, mean return, ...
for n in default det det_noscatter; do [ -f $OUT/det_physics/$n.md ] \
  && echo "$n: $(grep -A2 '^| success' $OUT/det_physics/$n.md | tail -1)"; done \
  | tee $OUT/det_physics/summary.txt

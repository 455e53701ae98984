#!/usr/bin/env bash
# GPU: does an XLA flag change what a Kinetix level does, and where? Session 61 found that under
# XLA_FLAGS=--xla_gpu_deterministic_ops=true one known-good h17_unicycle expert (4 seeds, default flags;
# .998 on a CPU and on a GPU without the flag) succeeds in .004 of its episodes on an H100, with or without
# XLA's scatter rewrite (experiments/results/kinetix_determinism_gpu/deterministic_ops_s61/). Per flag set,
# in a process of its own on one GPU:
#   - experiments.det_check trace: the physics alone (fixed actions) and the policy alone (fixed inputs);
#     all traces are then compared with the first (the CPU's, if runs/det_cpu.npz is carried) -> compare.md
#   - experiments.det_check scatter: vmapped scatter-adds shaped as jax2d's against a numpy loop -> scatter.md
#     (session 62 found the physics at fault under deterministic ops: ../det_physics_s62/ in the results)
#   - experiments.det_stages check, if runs/det_stages_cpu.npz is carried (made here by `python -m
#     experiments.det_stages make h17_unicycle --out runs/det_stages_cpu.npz`, 96 s on the 2-core CPU): each
#     part of jax2d's step on the CPU's saved inputs, against the CPU's outputs -> stages.md
#   - with DET_PROBES=1, experiments.expert_probe too (512 episodes) -> <name>.md, summary.txt
#   DET_TRACE=0 skips the trace (and so the expert); DET_NAMES="default det" runs only those flag sets.
# The flag sets: the default; deterministic ops; deterministic ops with the scatter rewrite off; autotuning
# off alone (deterministic ops turns it off too, so this asks whether that part is the cause).
#   carry [".whl", "runs/s62_det", "runs/det_cpu.npz", "runs/det_stages_cpu.npz"]
#        the expert (session 62's, from this script's returned h17_unicycle.npz, in runs/s62_det/experts/),
#        the stages' file (above) and a CPU trace of the expert, made here:
#        python -m experiments.det_check trace h17_unicycle --run-dir runs/s62_det --set ppo_seeds=4
#        --label cpu --out runs/det_cpu.npz (56 s on the 2-core CPU)
#   carry [".whl"]   without them: the expert is trained here first (~2 min, default flags), and the traces
#        are compared with the GPU's default-flag trace
#   bash experiments/gpu/det_physics.sh      -> $OUT/det_physics/ (DET_RUN=dir: the expert's run dir)
# Back: compare.md, scatter.md, stages.md, the trained expert if any, the rest packed in det_physics.tgz (a call
# returns at most 8 files; session 62's lost three of its four traces to that limit).
source experiments/gpu/setup.sh
run=${DET_RUN:-runs/s62_det}
stages=${DET_STAGES:-runs/det_stages_cpu.npz}  # experiments.det_stages make's file, if carried
d=$OUT/det_physics
mkdir -p $d
if [ "${DET_TRACE:-1}" = 1 ] && [ ! -f $run/experts/h17_unicycle.npz ]; then
  echo "$run/experts/h17_unicycle.npz not carried: training it here under the default flags"
  XLA_FLAGS= python3 -m acnet_jax.kinetix --preset full --run-dir $run --out $d/experts \
    --stage experts --set subset=h17_unicycle ppo_seeds=4 > $d/experts.log 2>&1 \
    || { echo "experts failed"; tail -20 $d/experts.log; exit 1; }
  cp $run/experts/h17_unicycle.npz $d/  # back home, for the CPU trace and the level's rerun
fi
names=(default det det_noscatter autotune0)
flags=("" "--xla_gpu_deterministic_ops=true"
       "--xla_gpu_deterministic_ops=true --xla_gpu_enable_scatter_determinism_expander=false"
       "--xla_gpu_autotune_level=0")
one() {  # name, XLA_FLAGS: the checks without the expert first, then the trace and the probe; failures logged
  local t=$SECONDS
  XLA_FLAGS="$2" python3 -m experiments.det_check scatter --label "$1" --out $d/scatter_$1.md \
    > $d/scatter_$1.log 2>&1 || { echo "scatter $1 failed"; tail -5 $d/scatter_$1.log; }
  [ -f $stages ] && { XLA_FLAGS="$2" python3 -m experiments.det_stages check $stages --label "$1" \
    --out $d/stages_$1.md > $d/stages_$1.log 2>&1 || { echo "stages $1 failed"; tail -5 $d/stages_$1.log; }; }
  if [ "${DET_TRACE:-1}" = 1 ]; then
    XLA_FLAGS="$2" python3 -m experiments.det_check trace h17_unicycle --run-dir $run --set ppo_seeds=4 \
      --label "$1" --out $d/trace_$1.npz > $d/trace_$1.log 2>&1 \
      || { echo "trace $1 failed"; tail -5 $d/trace_$1.log; return 1; }
  fi
  if [ "${DET_PROBES:-0}" = 1 ]; then
    XLA_FLAGS="$2" python3 -m experiments.expert_probe h17_unicycle --run-dir $run --set ppo_seeds=4 \
      --episodes ${DET_EPISODES:-512} --out $d/$1.md > $d/$1.log 2>&1 \
      || { echo "probe $1 failed"; tail -5 $d/$1.log; return 1; }
  fi
  echo "$1 (XLA_FLAGS='$2'): $((SECONDS - t)) s"
}
for i in ${!names[@]}; do
  [[ " ${DET_NAMES:-${names[*]}} " == *" ${names[$i]} "* ]] && one "${names[$i]}" "${flags[$i]}"
done
traces=$(for n in ${names[@]}; do [ -f $d/trace_$n.npz ] && echo $d/trace_$n.npz; done)
[ -f runs/det_cpu.npz ] && traces="runs/det_cpu.npz $traces"
[ -n "$traces" ] && { python3 -m experiments.det_check compare $traces --out $d/compare.md > $d/compare.log 2>&1 \
  && tail -n +3 $d/compare.md || { echo "compare failed"; tail -5 $d/compare.log; }; }
for n in ${names[@]}; do [ -f $d/scatter_$n.md ] && tail -n +3 $d/scatter_$n.md; done | tee $d/scatter.md
for n in ${names[@]}; do [ -f $d/stages_$n.md ] && tail -n +3 $d/stages_$n.md; done | tee $d/stages.md
[ -s $d/stages.md ] || rm -f $d/stages.md
for n in ${names[@]}; do [ -f $d/$n.md ] \
  && echo "$n: $(grep -A2 '^| success' $d/$n.md | tail -1)"; done > $d/summary.txt
[ -s $d/summary.txt ] && cat $d/summary.txt || rm -f $d/summary.txt
# a call returns at most 8 files: the rest (traces, logs, per-flag reports, the experts' report) in one
keep=(compare.md scatter.md stages.md summary.txt h17_unicycle.npz)
(cd $d && tar czf /tmp/det_physics.tgz $(printf -- '--exclude=%s ' ${keep[@]}) . \
   && find . -mindepth 1 $(printf -- '! -name %s ' ${keep[@]}) -delete && mv /tmp/det_physics.tgz .) \
   || echo "packing det_physics.tgz failed: the files stay as they are"
ls -la $d

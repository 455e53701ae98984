#!/usr/bin/env bash
# GPU: are the policies bit-identical when trained twice, in two processes, on one GPU? The Kinetix sweep
# resumes a cell only if the policies' fingerprint matches (experiments/results/kinetix/finishing.md, "When
# the machine is taken back");
# if two processes on one GPU disagree, a fresh machine will too, and resuming there never saves anything.
#   carry [".whl", "runs/ptest"]   runs/ptest/experts: a tiny run's experts (e.g. from a CPU `--preset tiny` run)
#   carry [".whl"]                 without them: trained here first, once, both runs' shared input (a warm
#                                  machine need not wait for the CPU: session 58 gave one back to make them)
#   bash experiments/gpu/determinism.sh      -> $OUT/determinism/{run1,run2}/stages.json, verdict.txt
# XLA_FLAGS=--xla_gpu_deterministic_ops=true (passed through, printed in the verdict) asks whether XLA's
# deterministic mode, which also turns autotuning off, makes the two agree where the default does not.
# Each process collects the data again from the same experts, so the data stage is compared too (obs_mean).
# Run 1 fills a fresh XLA cache that run 2 then compiles from, as in the recipe (the fresh machine unpacks the
# cache the lost one brought back), so both run the same programs, autotuning choices included.
source experiments/gpu/setup.sh
mkdir -p $OUT/determinism
if ! compgen -G "runs/ptest/experts/*.npz" > /dev/null; then  # none carried (an empty dir counts as none)
  echo "runs/ptest/experts not carried: training the tiny experts here"
  python3 -m acnet_jax.kinetix --preset ${DET_PRESET:-tiny} --run-dir runs/ptest --out $OUT/determinism/experts \
    --stage experts > $OUT/determinism/experts.log 2>&1 \
    || { echo "experts failed"; tail -20 $OUT/determinism/experts.log; exit 1; }
fi
# DET_PARALLEL=1 runs the two at once (about half the wall time, for a call with little budget left), each
# with its own empty cache and 40% of the GPU's memory: a stricter test, since each autotunes on its own.
rm -rf runs/xla_cache_det*
one() {  # one process: run i, compiling through cache dir $2
  local i=$1 t=$SECONDS
  rm -rf runs/ptest_$i && mkdir -p runs/ptest_$i && cp -r runs/ptest/experts runs/ptest_$i/
  python3 -m acnet_jax.kinetix --preset ${DET_PRESET:-tiny} --run-dir runs/ptest_$i --out $OUT/determinism/run$i \
    --stage data,policies --xla-cache $2 > $OUT/determinism/run$i.log 2>&1 \
    || { echo "run $i failed"; tail -20 $OUT/determinism/run$i.log; return 1; }
  echo "run $i: $((SECONDS - t)) s"; cp runs/ptest_$i/data.json $OUT/determinism/run$i/
}
if [ "${DET_PARALLEL:-0}" = 1 ]; then
  export XLA_PYTHON_CLIENT_MEM_FRACTION=0.4
  one 1 runs/xla_cache_det1 & p1=$!; one 2 runs/xla_cache_det2 & p2=$!
  wait $p1; r1=$?; wait $p2 && [ $r1 = 0 ] || exit 1  # both waited for, whichever fails
else
  one 1 runs/xla_cache_det && one 2 runs/xla_cache_det || exit 1
fi
python3 - <<'EOF' | tee $OUT/determinism/verdict.txt
import json, os
d = os.environ["OUT"] + "/determinism"
st = [json.load(open(f"{d}/run{i}/stages.json")) for i in (1, 2)]
fp = [s["policies"]["fingerprint"] for s in st]
dat = [json.load(open(f"{d}/run{i}/data.json")) for i in (1, 2)]
same_data = dat[0]["report"]["obs_mean"] == dat[1]["report"]["obs_mean"]
print(f"device {st[0]['policies']['device']}, commit {st[0]['policies']['commit']}, "
      f"DET_PARALLEL={os.environ.get('DET_PARALLEL', '0')}, XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")
print(f"data obs_mean identical: {same_data}")
print(f"policies fingerprint: run1 {fp[0]}, run2 {fp[1]} -> {'IDENTICAL' if fp[0] == fp[1] else 'DIFFERENT'}")
EOF

#!/usr/bin/env bash
# CPU dry run of the one-level checkpoint carry (experiments/results/kinetix/finishing.md, steps 2-4), through
# the GPU scripts themselves, on the tiny preset: machine A = /tmp/dryA, machine B = /tmp/dryB (fresh clones).
# Needs the checkout's .venv (make install) and a tiny run's gears expert in runs/ptest/experts/ (`python -m
# acnet_jax.kinetix --preset tiny --run-dir runs/ptest --out runs/ptest_out --stage experts`, ~3 min).
set -euo pipefail
src=$(git -C "$(dirname "$0")" rev-parse --show-toplevel); commit=$(git -C $src rev-parse --short HEAD)
export PATH=$src/.venv/bin:$PATH
mkdir -p /tmp/site && touch /tmp/site/.installed   # setup.sh: no wheels to install here (the venv has them)
cmd() { KX_PRESET=tiny KX_CKPT=1 KX_SUBSET=gears KX_OUT=runs/kinetix_gears ACNET_COMMIT=$commit WATCH_S=900 \
  bash experiments/gpu/kinetix_group.sh 0 2000; }
# machine A: the level as its own group (its expert carried in, as experts.tgz from an earlier call would be)
rm -rf /tmp/dryA /tmp/dryB /tmp/outA /tmp/outB && mkdir -p /tmp/outA /tmp/outB
git clone -q $src /tmp/dryA && cd /tmp/dryA
mkdir -p runs/kinetix/experts && cp $src/runs/ptest/experts/gears.npz runs/kinetix/experts/
t=$SECONDS; OUT=/tmp/outA cmd > /tmp/outA.txt 2>&1; echo "machine A: $((SECONDS - t)) s"; ls -l /tmp/outA
# here: the snapshot unpacked as the recipe says; the sweep cut after 4 of its 7 cells, emulated
git clone -q $src /tmp/dryB && cd /tmp/dryB && mkdir -p runs/kinetix/experts
tar xzf /tmp/outA/state.tgz -C runs && tar xzf /tmp/outA/kinetix_out.tgz -C runs && cp $src/runs/ptest/experts/gears.npz runs/kinetix/experts/
for f in /tmp/outA/group_*.ckpt; do n=$(basename $f); g=${n%%.*}; mv $f runs/kinetix/$g/${n#*.}; done
g=$(ls -d runs/kinetix/group_*); head -4 $g/sweep_cells.jsonl > /tmp/c4 && mv /tmp/c4 $g/sweep_cells.jsonl
rm -f $g/sweep.csv $g/sweep_meta.json
find runs -type f | sort | xargs ls -l
# machine B: the same command on the carried run dir
t=$SECONDS; OUT=/tmp/outB cmd > /tmp/outB.txt 2>&1; echo "machine B: $((SECONDS - t)) s"; ls -l /tmp/outB
mkdir -p /tmp/resA /tmp/resB && tar xzf /tmp/outA/kinetix_out.tgz -C /tmp/resA && tar xzf /tmp/outB/kinetix_out.tgz -C /tmp/resB
grep -E "resumed|resuming|swept with other|fingerprint|Traceback|Error" /tmp/resB/kinetix_gears/kinetix.log || true
cmp /tmp/resA/kinetix_gears/sweep.csv /tmp/resB/kinetix_gears/sweep.csv && echo "sweep.csv identical to machine A's"
python3 -c "import json; s = json.load(open('/tmp/resB/kinetix_gears/stages.json')); print({k: v.get('commit') for k, v in s.items()}, s['sweep'].get('cells_resumed'))"

#!/usr/bin/env bash
# GPU: level group N (SIZE levels, default 4, in acnet_jax.kinetix_stages.LEVELS order): experts (for its levels
# with none in runs/kinetix/experts/), data, policies and the sweep on those levels within one device call,
# outputs in runs/kinetix_gN (back as $OUT/kinetix_out.tgz, the new experts as $OUT/experts.tgz).
#   carry [".whl"] (+ "runs/kinetix/experts", "runs/xla_cache.tgz" when they came back)
#   ACNET_COMMIT=<commit> bash experiments/gpu/kinetix_group.sh N [DEADLINE_S] [SIZE]
# N = substitutes: the four stand-ins, screened first (experts for every envs.kinetix.SUBSTITUTE_CANDIDATES
# level, the best solved per missing RTC level chosen), then run as group 2 (outputs in runs/kinetix_g2).
# Rerun the same command on the same (warm) machine to resume a group whose sweep hit the deadline: the
# policies and finished cells are in runs/kinetix/group_*/ and the compiles in runs/xla_cache (groups of one
# size share every program, so a second group on a warm machine compiles nothing).
# Then, here: python -m acnet_jax.kinetix --out experiments/results/kinetix --merge <the groups' out dirs>
source experiments/gpu/setup.sh
n=${1:?group index or substitutes}; deadline=${2:-470}; size=${3:-4}
if [ "$n" = substitutes ]; then
  export KX_OUT=${KX_OUT:-runs/kinetix_g2}
  args="--screen-substitutes"
else
  export KX_OUT=${KX_OUT:-runs/kinetix_g$n}
  # KX_SUBSET=a,b names the levels instead (groups of mixed sizes: a level's random numbers do not depend on
  # its group, kinetix_stages.level_keys)
  subset=${KX_SUBSET:-$(python3 -c "from acnet_jax.kinetix_stages import LEVELS; print(','.join(LEVELS[$size * $n: $size * ($n + 1)]))")}
  [ -n "$subset" ] || { echo "group $n of size $size is past the last level"; exit 1; }
  # KX_SET="name=value ..." adds preset knobs, e.g. KX_SET=sweep_budget_s=700 for a one-level sweep in one go
  args="--set subset=$subset ${KX_SET:-}"
fi
# WATCH_S < the run's length returns early with a snapshot (a machine taken back mid-call returns nothing);
# follow with `KX_OUT=runs/kinetix_gN bash experiments/gpu/watch.sh S` calls within the 30 s idle window.
bash experiments/gpu/kinetix_full.sh $args --deadline-s $deadline && bash experiments/gpu/watch.sh ${WATCH_S:-$((deadline + 85))}

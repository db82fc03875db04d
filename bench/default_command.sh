#!/bin/bash
# The default command on the built-in scenes as `sasse render` writes them, with depth
# and without (triangulation), timed per stage by bench/train_cost.py (cold feature
# cache), then `sasse eval` of each file on its test split.  Then the cost on 1,000
# training images (5 sequences of 250, seq-05 the test split), cold and warm.
#
#   bash bench/default_command.sh WORKDIR
#   SCENES="hall-nodepth" ROOM1000=0 bash bench/default_command.sh WORKDIR   # a subset
#   SEED=1 TAG=-seed1 ROOM1000=0 bash bench/default_command.sh WORKDIR2       # scenes rendered anew
#
# Writes bench/results/train_default$TAG.json, bench/results/train_cost_room1000.json and
# WORKDIR/eval-SCENE.json (copied to bench/results/default_command_eval_SCENE$TAG.json).
# SEED (default 0) is `sasse render --seed`: another seed gives other trajectories and
# noise over the same textures, scenes no choice of the library was made on.
set -u
R=${1:?usage: bench/default_command.sh WORKDIR}
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1
for s in room hall; do
  [ -f $R/$s/.done ] || { rm -rf $R/$s; sasse render $R/$s --scene $s --seed ${SEED:-0} && touch $R/$s/.done; }
  # the same images without their depth: what triangulation gets
  [ -d $R/$s-nodepth ] || { mkdir -p $R/$s-nodepth && (cd $R/$s && find . -type d -exec mkdir -p $R/$s-nodepth/{} \; \
      && find . -type f ! -name '*.depth.png' ! -name .done -exec cp -l {} $R/$s-nodepth/{} \;); }
done
for s in ${SCENES:-room hall room-nodepth hall-nodepth}; do
  echo "=== $s $(date +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
  python bench/train_cost.py $R/$s --label default --cold --cache $R/cache-$s --keep-model $R/$s.sasse \
      --out bench/results/train_default${TAG:-}.json
  sasse eval $R/$s.sasse $R/$s --json --jobs 2 > $R/eval-$s.json 2> $R/eval-$s.err
  cp $R/eval-$s.json bench/results/default_command_eval_$s${TAG:-}.json
done
[ "${ROOM1000:-1}" = 1 ] || exit 0          # ROOM1000=0: the four scenes only
[ -f $R/room1000/.done ] || { rm -rf $R/room1000; sasse render $R/room1000 --scene room --sequences 5 --frames 250 \
    && touch $R/room1000/.done; }
for c in --cold ""; do
  echo "=== room1000 $c $(date +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
  python bench/train_cost.py $R/room1000 --label default $c --cache $R/cache-room1000 --keep-model $R/room1000.sasse \
      --out bench/results/train_cost_room1000.json
done
sasse eval $R/room1000.sasse $R/room1000 --json --jobs 2 > $R/eval-room1000.json 2> $R/eval-room1000.err
cp $R/eval-room1000.json bench/results/default_command_eval_room1000.json

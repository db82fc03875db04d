#!/bin/bash
# The default command on the built-in scenes exported by bench/export_scene.py: as a
# COLMAP workspace written by pycolmap (points3D from the rendered depth, and without
# points3D) and as mapping/query kaptures written by the kapture package.  Each export
# is trained as bench/default_command.sh trains its source (bench/train_cost.py: cold
# feature cache, --jobs 2, OMP_NUM_THREADS=1; the COLMAP ones with the export's
# --test-list, the split a COLMAP model does not carry), then `sasse eval` on its test
# split.  FORMATS (default "colmap colmap-nopoints kapture") and SCENES (default "room
# hall") choose the runs; FORMATS=colmap-corner is the COLMAP export with its principal
# point and keypoints from the pixel corner, as COLMAP's own files are (+0.5 px).
#
#   bash bench/default_command_exports.sh DATA WORKDIR
#
# DATA holds room/ and hall/ as bench/default_command.sh renders them (`sasse render
# DATA/SCENE --scene SCENE`, depth beside the colour).  Writes
# bench/results/default_command_exports_train.json (per stage, one record a run),
# WORKDIR/eval-SCENE-FORMAT.json, and bench/results/default_command_exports.json
# (the table: bench/exports_table.py).
set -u
D=${1:?usage: bench/default_command_exports.sh DATA WORKDIR}
R=${2:?usage: bench/default_command_exports.sh DATA WORKDIR}
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1
mkdir -p $R
for s in ${SCENES:-room hall}; do
  for f in ${FORMATS:-colmap colmap-nopoints kapture}; do
    [ -f $R/$s-$f.done ] && continue
    rm -rf $R/$s-$f
    case $f in
      colmap) opt="--format colmap";;
      colmap-nopoints) opt="--format colmap --no-points";;
      colmap-corner) opt="--format colmap --colmap-pixels";;   # principal point and keypoints as COLMAP measures them
      kapture) opt="--format kapture";;
    esac
    python bench/export_scene.py $D/$s $R/$s-$f $opt | tee $R/export-$s-$f.log && touch $R/$s-$f.done
  done
done
for s in ${SCENES:-room hall}; do
  for f in ${FORMATS:-colmap colmap-nopoints kapture}; do
    split=(); [ $f = kapture ] || split=(--test-list $R/$s-$f/test_list.txt)
    echo "=== $s $f $(date +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
    python bench/train_cost.py $R/$s-$f --label "$s $f" --cold --cache $R/cache-$s-$f --keep-model $R/$s-$f.sasse \
        --out bench/results/default_command_exports_train.json -- "${split[@]}"
    sasse eval $R/$s-$f.sasse $R/$s-$f "${split[@]}" --json --jobs 2 > $R/eval-$s-$f.json 2> $R/eval-$s-$f.err
  done
done
python bench/exports_table.py $R --out bench/results/default_command_exports.json --formats ${FORMATS:-colmap colmap-nopoints kapture}

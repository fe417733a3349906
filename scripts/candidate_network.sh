#!/usr/bin/env bash
# Everything that decides whether a trained network ships, in one unattended run (DEVELOPERS.md,
# "Shipping new default weights"): the network's held-out record, and a fusion model retrained on it by
# the shipped recipe with its held-out record, KITTI 2012 cross-validation and cloud benchmark.
#
#   scripts/candidate_network.sh CHECKPOINT OUT [--search-bins full|adaptive] [--regression-radius R] [--subpixel cost]
#                                [--gate]
#
# OUT/weights/default.safetensors   the network in shipped form (float16) with its validation record
# OUT/net_table.md                  its per-scene table against SGM (MODEL_CARD.md's)
# OUT/fusion.safetensors            the fusion model trained on it, with its validation record
# OUT/fusion_table.md               its per-scene table (FUSION_CARD.md's), OUT/kitti_cv.md, OUT/cloud.md
# OUT/*.log                         each step's output
#
# The fusion is trained in a throw-away git worktree of HEAD (REPO-candidate, beside it) whose
# cfpnet/weights/default.safetensors is the candidate, so nothing in this checkout changes. Shipping is
# then copying the two files into the package (the fusion's metadata fields `command`,
# `training_families`, `cloud_min_confidence` are taken over from the shipped fusion file here) and the
# docs. Smoke run: HELDOUT=../shared/data/middlebury2001 FUSION_DATA=../shared/data/kitti2012
# FUSION_FAMILY_WEIGHTS=kitti2012+relit=0.5 FUSION_STEPS=20.
# About 40 minutes on 2 cores (two fusion members and the two KITTI folds run in parallel); --gate adds
# about 25 (the scenes cached again with the third candidate; two half-resolution gate members for the model
# and for each fold).
set -euo pipefail
ckpt=$(realpath "$1"); out=$(realpath -m "$2"); shift 2
search=full
ship_opts=()
gate=0  # also the gate (SGM or SGM at half resolution where the model takes SGM; fusion.train --gate-of)
while [ $# -gt 0 ]; do
  case $1 in
    --search-bins) search=$2; shift 2 ;;
    --regression-radius) ship_opts+=(--regression-radius "$2"); shift 2 ;;
    --subpixel) ship_opts+=(--subpixel "$2"); shift 2 ;;
    --gate) gate=1; shift ;;
    *) echo "candidate_network.sh: unknown option $1" >&2; exit 2 ;;
  esac
done
repo=$(realpath "$(dirname "$0")/..")
py=$repo/.venv/bin/python
D=$(realpath "$repo/../shared/data")
# smoke runs may narrow these: HELDOUT (the record's scenes), FUSION_DATA (training families),
# FUSION_FAMILY_WEIGHTS, FUSION_STEPS
H=${HELDOUT:-"$D/middlebury2001 $D/middlebury2003 $D/middlebury2014_q $D/eth3d $D/kitti2015"}
# shellcheck disable=SC2206
fdata=(${FUSION_DATA:-$D/middlebury2005_2006 $D/kitti2012})
mkdir -p "$out/weights"
cd "$repo"
"$py" scripts/ship_weights.py --out-dir "$out/weights" ship --search-bins "$search" "${ship_opts[@]}" "$ckpt" | tee "$out/ship.log"
net="$out/weights/default.safetensors"
ev=("$py" -m stereopipe -q eval)
# shellcheck disable=SC2086
"${ev[@]}" --method cfpnet --no-fusion --weights "$net" -o "$out/eval_cfpnet" $H > "$out/eval_cfpnet.log" 2>&1
# shellcheck disable=SC2086
"${ev[@]}" --method sgm -o "$out/eval_sgm" $H > "$out/eval_sgm.log" 2>&1
# shellcheck disable=SC2086
"${ev[@]}" --method cfpnet --fusion --weights "$net" -o "$out/eval_fusion" $H > "$out/eval_fusion.log" 2>&1
"$py" scripts/ship_weights.py --out-dir "$out/weights" record --cfpnet "$out/eval_cfpnet" --sgm "$out/eval_sgm" \
  --fusion "$out/eval_fusion" > "$out/net_table.md"
head -1 "$out/net_table.md"

wt="$repo-candidate"  # beside the checkout, so that its ../shared/data is the same
git worktree remove --force "$wt" 2>/dev/null || true
git worktree add --detach "$wt" HEAD > /dev/null
trap 'git -C "$repo" worktree remove --force "$wt" 2> /dev/null || true' EXIT
cp "$net" "${net%.safetensors}.json" "$wt/cfpnet/weights/"
cd "$wt"
export PYTHONPATH="$wt"  # the worktree's packages before the editable install's (scripts and benchmarks too)
cache="$out/fusion_cache"
# shellcheck disable=SC2206
fweights=(${FUSION_FAMILY_WEIGHTS:-middlebury2005_2006+relit=0.5 kitti2012+relit=0.5})
common=(--data "${fdata[@]}" --cache "$cache" --relit --family-weight "${fweights[@]}"
        --steps "${FUSION_STEPS:-4000}" --seed 0 --threads 1)
# train_gates MODEL NAME: the two gate members for MODEL (gap, bad2 weighting) in parallel, stored in it
train_gates() {
  local model=$1 name=$2; shift 2
  "$py" -m stereopipe.fusion.train "${common[@]}" "$@" --gate-of "$model" --scale 2 --select-weighting gap \
    --out "$out/${name}_gate_gap.safetensors" > "$out/${name}_gate_gap.log" 2>&1 &
  local g1=$!
  "$py" -m stereopipe.fusion.train "${common[@]}" "$@" --gate-of "$model" --scale 2 --select-weighting bad2 \
    --out "$out/${name}_gate_bad2.safetensors" > "$out/${name}_gate_bad2.log" 2>&1 &
  local g2=$!
  wait "$g1"; wait "$g2"
  "$py" -m stereopipe.fusion.train --merge "$model" --gate "$out/${name}_gate_gap.safetensors" \
    "$out/${name}_gate_bad2.safetensors" --out "$model" >> "$out/merge.log" 2>&1
}
"$py" -m stereopipe.fusion.train "${common[@]}" --steps 1 --threads 2 --out "$out/cache_only.safetensors" > "$out/cache.log" 2>&1
"$py" -m stereopipe.fusion.train "${common[@]}" --select-weighting gap --out "$out/S0.safetensors" > "$out/S0.log" 2>&1 &
p1=$!
"$py" -m stereopipe.fusion.train "${common[@]}" --select-weighting bad2 --out "$out/B0.safetensors" > "$out/B0.log" 2>&1 &
p2=$!
wait "$p1"; wait "$p2"  # each by its pid, so that a failed member stops the run (set -e)
"$py" -m stereopipe.fusion.train --merge "$out/S0.safetensors" "$out/B0.safetensors" --out "$out/fusion.safetensors" > "$out/merge.log" 2>&1
if [ "$gate" = 1 ]; then train_gates "$out/fusion.safetensors" fusion; fi
"$py" - "$out/fusion.safetensors" "$repo/stereopipe/fusion/weights/fusion.safetensors" <<'EOF'
import sys
from stereopipe.fusion.weights import read_fusion_metadata, update_fusion_metadata
shipped = read_fusion_metadata(sys.argv[2])
update_fusion_metadata(sys.argv[1], **{k: shipped[k] for k in ("command", "training_families", "cloud_min_confidence")
                                       if k in shipped})
EOF
# shellcheck disable=SC2086
"$py" scripts/ship_fusion.py "$out/fusion.safetensors" $H --table "$out/fusion_table.md" > "$out/fusion.log" 2>&1
tail -3 "$out/fusion.log"
a=(); b=()
for i in 0 1 2 3 4; do a+=("kitti2012/00000${i}_10"); done
for i in 5 6 7 8 9; do b+=("kitti2012/00000${i}_10"); done
"$py" -m stereopipe.fusion.train "${common[@]}" --select-weighting gap --exclude "${a[@]}" --out "$out/foldA.safetensors" > "$out/foldA.log" 2>&1 &
p1=$!
"$py" -m stereopipe.fusion.train "${common[@]}" --select-weighting gap --exclude "${b[@]}" --out "$out/foldB.safetensors" > "$out/foldB.log" 2>&1 &
p2=$!
wait "$p1"; wait "$p2"
if [ "$gate" = 1 ]; then
  train_gates "$out/foldA.safetensors" foldA --exclude "${a[@]}"
  train_gates "$out/foldB.safetensors" foldB --exclude "${b[@]}"
fi
"$py" scripts/fusion_kitti_cv.py "$cache" "$out/foldA.safetensors" "$out/foldB.safetensors" --data "$D/kitti2012" > "$out/kitti_cv.md" 2>&1
tail -2 "$out/kitti_cv.md"
cp "$out/fusion.safetensors" stereopipe/fusion/weights/fusion.safetensors
"$py" benchmarks/cloud_accuracy.py --method fusion sgm --thresholds auto 0.7 > "$out/cloud.md" 2>&1
tail -4 "$out/cloud.md"
echo "candidate_network: done; the files are in $out"

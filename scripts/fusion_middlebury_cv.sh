#!/bin/bash
# Two-fold cross-validation models of the fusion on Middlebury 2005/2006, for choices that must not be
# made on the held-out scenes (FUSION_CARD.md, "Heavier refinement"):
#
#     scripts/fusion_middlebury_cv.sh OUT
#
# Per fold, a model (the shipped recipe's gap member) trained without the fold's scenes and their relit
# copies, and its half-resolution gate (gap), merged into OUT/foldA.safetensors (trained without MA, the
# scenes it scores) and OUT/foldB.safetensors (without MB). Uses the training cache runs/fusion_cache (its
# files with and without the third candidate; made on first use). About 25 minutes on 2 cores. Then:
#
#     .venv/bin/python scripts/refine_variants.py ../shared/data/middlebury2005_2006 \
#         --fold OUT/foldA.safetensors:Aloe,Baby1,Baby3,Bowling1,Cloth1,Cloth3,Dolls,Laundry,Midd2,Monopoly,Rocks2,Wood2 \
#         --fold OUT/foldB.safetensors:Art,Baby2,Books,Bowling2,Cloth2,Cloth4,Flowerpots,Midd1,Moebius,Rocks1,Wood1
set -euo pipefail
out=${1:?usage: scripts/fusion_middlebury_cv.sh OUT}
cd "$(dirname "$0")/.."
mkdir -p "$out"
py=.venv/bin/python
MA="Aloe Baby1 Baby3 Bowling1 Cloth1 Cloth3 Dolls Laundry Midd2 Monopoly Rocks2 Wood2"
MB="Art Baby2 Books Bowling2 Cloth2 Cloth4 Flowerpots Midd1 Moebius Rocks1 Wood1"
common=(--data ../shared/data/middlebury2005_2006 ../shared/data/kitti2012 --relit
        --family-weight middlebury2005_2006+relit=0.5 kitti2012+relit=0.5 --steps 4000 --seed 0 --threads 1
        --select-weighting gap)
exA=(); for s in $MA; do exA+=("middlebury2005_2006/$s"); done
exB=(); for s in $MB; do exB+=("middlebury2005_2006/$s"); done
# the cache first, by one process (two filling it at once would compute every scene twice)
$py -m stereopipe.fusion.train "${common[@]}" --cache runs/fusion_cache --steps 1 --threads 2 \
    --out "$out/cache_only.safetensors" > "$out/cache.log" 2>&1
$py -m stereopipe.fusion.train "${common[@]}" --cache runs/fusion_cache --exclude "${exA[@]}" \
    --out "$out/mainA.safetensors" > "$out/mainA.log" 2>&1 &
$py -m stereopipe.fusion.train "${common[@]}" --cache runs/fusion_cache --exclude "${exB[@]}" \
    --out "$out/mainB.safetensors" > "$out/mainB.log" 2>&1 &
wait
# the scenes with the third candidate (cache files ending __c3), again by one process
$py -m stereopipe.fusion.train "${common[@]}" --cache runs/fusion_cache --scale 2 --gate-of "$out/mainA.safetensors" \
    --steps 1 --threads 2 --out "$out/cache_c3_only.safetensors" > "$out/cache_c3.log" 2>&1
$py -m stereopipe.fusion.train "${common[@]}" --cache runs/fusion_cache --scale 2 --gate-of "$out/mainA.safetensors" \
    --exclude "${exA[@]}" --out "$out/gateA.safetensors" > "$out/gateA.log" 2>&1 &
$py -m stereopipe.fusion.train "${common[@]}" --cache runs/fusion_cache --scale 2 --gate-of "$out/mainB.safetensors" \
    --exclude "${exB[@]}" --out "$out/gateB.safetensors" > "$out/gateB.log" 2>&1 &
wait
$py -m stereopipe.fusion.train --merge "$out/mainA.safetensors" --gate "$out/gateA.safetensors" --out "$out/foldA.safetensors"
$py -m stereopipe.fusion.train --merge "$out/mainB.safetensors" --gate "$out/gateB.safetensors" --out "$out/foldB.safetensors"

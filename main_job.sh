#!/usr/bin/env bash
# The main job on a small default (minutes on 2 cores; the README gives the measured time, command and machine):
# make a small `cpu`-rig dataset of VARIED acrylic phantoms (pose, relief, vessels, plate haze, light and exposure
# drawn per sample), train SDMNet at the `cpu` preset (our recipe: SGBM proxy labels, batch-statistics batch norm,
# a small PSMNet-family network), score it beside OpenCV SGBM and the two oracles (flat map, least-squares plane)
# on a test split of 8 pairs with 95 % bootstrap intervals and paired differences, and say where the results are.
# Every step resumes: run it again after an interruption and finished work is kept.
# Knobs (environment): OUT (runs/quickstart), SCENE (scenes/acrylic_varied.toml), PAIRS (24), SPLIT (12/4/8),
# ITERATIONS (unset: the preset's own budget, 1200), QUALITY (quick: draft at half the samples, which keeps the
# acrylic vessel's contrast within 0.01 of a converged render in `vein-factory bench optics --scene acrylic`).
set -euo pipefail
cd "$(dirname "$0")"
OUT=${OUT:-runs/quickstart}
SCENE=${SCENE:-scenes/acrylic_varied.toml}
PAIRS=${PAIRS:-24}
SPLIT=${SPLIT:-12/4/8}
ITERATIONS=${ITERATIONS:-}
QUALITY=${QUALITY:-quick}
BIN=.venv/bin

"$BIN/vein-factory" dataset --scene "$SCENE" --rig cpu --quality "$QUALITY" \
  --n "$PAIRS" --split "$SPLIT" --seed 1 --out "$OUT/data"
"$BIN/vein-factory" validate "$OUT/data"
"$BIN/vein-factory" preview "$OUT/data" --out "$OUT/preview.png"

extra=()
[ -n "$ITERATIONS" ] && extra+=(--iterations "$ITERATIONS")
[ -f "$OUT/sdmnet/ckpt.pt" ] && extra+=(--resume)
"$BIN/sdmnet" train --data "$OUT/data" --preset cpu --out "$OUT/sdmnet" "${extra[@]}"

"$BIN/sdmnet" compare --data "$OUT/data" --split test --runs "$OUT/sdmnet" --sgbm --out "$OUT/compare"

echo
echo "main job done:"
echo "  dataset        $OUT/data (contact sheet $OUT/preview.png)"
echo "  SDMNet run     $OUT/sdmnet (ckpt.pt, log.jsonl, loss_curve.png)"
echo "  comparison     $OUT/compare (table and figure beside SGBM)"
ls "$OUT/compare"

#!/usr/bin/env bash
# Install everything (idempotent), then run the main job end to end on an embedded
# default: a simulated small two-epoch scene, its displacement field, and the scores.
# Usage: bash scripts/demo.sh [OUT_DIR]   (default: demo/)
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
OUT=${1:-demo}
DVF=.venv/bin/dvfgeo
$DVF simulate "$OUT/scene" --preset small --seed 0 --overwrite
echo "== reference field 1: the ground truth itself (must score perfectly)"
$DVF evaluate --dvf "$OUT/scene/truth.laz" --truth "$OUT/scene" --json "$OUT/score-truth.json"
echo "== reference field 2: C2C nearest-neighbour vectors"
$DVF run --source "$OUT/scene/source.laz" --target "$OUT/scene/target.laz" \
  --out "$OUT/c2c" --method c2c --overwrite
$DVF evaluate --dvf "$OUT/c2c/displacements.laz" --truth "$OUT/scene" --json "$OUT/score-c2c.json"
echo "== dvf-geo 3d mode"
$DVF run --source "$OUT/scene/source.laz" --target "$OUT/scene/target.laz" \
  --out "$OUT/dvf3d" --mode 3d --overwrite
$DVF evaluate --dvf "$OUT/dvf3d/displacements.laz" --truth "$OUT/scene" --json "$OUT/score-dvf3d.json"
echo "== dvf-geo fusion mode (point clouds + the camera images)"
$DVF run --source "$OUT/scene/source.laz" --target "$OUT/scene/target.laz" \
  --source-images "$OUT/scene/images/source" --source-cameras "$OUT/scene/cameras/source" \
  --target-images "$OUT/scene/images/target" --target-cameras "$OUT/scene/cameras/target" \
  --out "$OUT/dvf" --overwrite
$DVF evaluate --dvf "$OUT/dvf/displacements.laz" --truth "$OUT/scene" --json "$OUT/score-dvf.json"
echo "== comparison with the simulated check points (GNSS / total station), and the report"
$DVF compare --dvf "$OUT/dvf/displacements.laz" --stations "$OUT/scene/stations.csv" \
  --out "$OUT/compare" --overwrite
$DVF report "$OUT/dvf" --compare "$OUT/compare" --truth "$OUT/scene" --overwrite

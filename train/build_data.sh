#!/usr/bin/env bash
# Builds the focusing network's training data: simulated bins (focusreg synth --labels) of the
# pybullet random_urdfs objects, turned into samples by `focusreg train-data`.
#   train/build_data.sh DATA [FIRST_TRAIN COUNT_TRAIN FIRST_VAL COUNT_VAL]
# Objects FIRST_TRAIN.. are for training, FIRST_VAL.. for validation (disjoint ranges).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
DATA="${1:?usage: build_data.sh DATA}"
FT="${2:-0}"; NT="${3:-500}"; FV="${4:-950}"; NV="${5:-50}"
BIN="${FOCUSREG_BIN:-$ROOT/target/release/focusreg}"
[ -x "$BIN" ] || (cd "$ROOT" && cargo build --release)
python3 "$ROOT/train/objects.py" --out "$DATA/objects" --first 0 --count 1000
make_set() {  # set-dir first count scenes-per-object
  local out="$1" first="$2" count="$3" per="$4"
  for ((k = first; k < first + count; k++)); do
    local id; id=$(printf '%03d' "$k")
    [ -f "$out/scenes/urdf${id}_000/labels.bin" ] && continue
    # Alternate uniform orientations with resting ones (like the physics-based bench piles),
    # and add distractors to every third object.
    local tries=1; (( k % 2 )) && tries=8
    local clutter=0; (( k % 3 == 0 )) && clutter=3
    "$BIN" synth --mesh "$DATA/objects/urdf$id.obj" --out "$out" --scenes "$per" --seed $((1000 * k)) \
      --orientation-tries "$tries" --clutter "$clutter" --n-min 4 --n-max 20 --labels >/dev/null 2>&1 \
      || echo "synth failed for urdf$id (skipped)"
  done
}
make_set "$DATA/sets/val" "$FV" "$NV" 1
"$BIN" train-data --set "$DATA/sets/val" --out "$DATA/samples/val"
# Training samples in chunks, so that training can start on the first ones (it rescans).
for ((c = FT; c < FT + NT; c += 25)); do
  make_set "$DATA/sets/train" "$c" $(( c + 25 <= FT + NT ? 25 : FT + NT - c )) 2
  "$BIN" train-data --set "$DATA/sets/train" --out "$DATA/samples/train"
done

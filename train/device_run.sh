#!/usr/bin/env bash
# The matching network's training on an accelerator machine, in one bounded call:
#
#   train/device_run.sh pack                 # here: .device/ with what the machine needs
#   train/device_run.sh run OUT [MINUTES]    # there (or here, tiny, to check it): data, training, export
#   train/device_run.sh adopt DIR            # here: DIR = what came back; ships it to models/match/
#
# `pack` (on the development machine) writes the git-ignored .device/: a stripped release
# build of focusreg, the training objects (train/objects.py: the pybullet wheel's meshes), and
# the last checkpoint with its curve (DATA/match-run/, else the shipped one in models/match/),
# so that a run continues the last. Name `.device` in the device tool's `carry`.
#
# `run` builds the crops on every core (one `focusreg synth` + `train-match-data` per object, in
# parallel), trains with `--device auto` (the GPU where torch sees one) for MINUTES (default 6),
# exports to OUT/match (the ONNX graphs, config.json and the curve of models/match/) and copies
# the checkpoint to OUT: eight files, within what the device tool brings back. It uses the
# machine's own python3 with torch, onnx and onnxruntime (the accelerator image has them); no
# downloads. Sizes come from the environment: TRAIN_OBJECTS (default 400) and VAL_OBJECTS (30)
# objects, SCENES per object (2), STEPS (the schedule's total; a run stops at MINUTES and the
# next continues). TINY=1 is the check on a 2-core CPU: 2 + 1 objects, 1 scene each, 3 steps,
# 120x90 images.
#
# `adopt` makes that checkpoint DATA/match-run/last.pt and models/match/last.pt (committed with
# the graphs, so the next `pack` on any checkout carries it on) and exports it here to
# models/match/ with fresh golden parity data in tests/data/match_golden/ (a validation
# object's crop made here, as train/run_match.sh does); then `cargo test --release --test
# learned_match`, and ship it only where the bench measures it better.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
PACK="$ROOT/.device"
DATA="${DATA:-$ROOT/train-data}"
cmd=${1:?usage: device_run.sh pack | run OUT [MINUTES] | adopt DIR}
# The model views the network is trained on (train/config.py MATCH network model_views).
MODEL_VIEWS=$(cd "$ROOT/train" && python3 -c 'import config; print(config.MATCH["network"].get("model_views", 0))')

if [ "$cmd" = pack ]; then
  (cd "$ROOT" && cargo build --release --bin focusreg -q)
  mkdir -p "$PACK"
  strip -o "$PACK/focusreg" "$ROOT/target/release/focusreg"
  [ -d "$DATA/objects" ] || python3 "$ROOT/train/objects.py" --out "$DATA/objects" --first 0 --count 1000
  rm -rf "$PACK/objects" && cp -r "$DATA/objects" "$PACK/objects"
  rm -f "$PACK/last.pt" "$PACK/training_curve.csv"
  # The local run's checkpoint, else the shipped network's (committed by `adopt`).
  from="$DATA/match-run"
  [ -f "$from/last.pt" ] || from="$ROOT/models/match"
  for f in last.pt training_curve.csv; do
    if [ -f "$from/$f" ]; then cp "$from/$f" "$PACK/$f"; fi
  done
  du -sh "$PACK"
  exit 0
fi

if [ "$cmd" = adopt ]; then
  DIR=${2:?usage: device_run.sh adopt DIR}
  PY=${PYTHON:-$DATA/venv/bin/python}
  MODELS_OUT=${MODELS_OUT:-$ROOT/models/match}
  GOLDEN_OUT=${GOLDEN_OUT:-$ROOT/tests/data/match_golden}
  (cd "$ROOT" && cargo build --release --bin focusreg -q)
  mkdir -p "$DATA/match-run"
  cp "$DIR/last.pt" "$DIR/match/training_curve.csv" "$DATA/match-run/"
  set="$DATA/adopt/set"; crops="$DATA/adopt/crops"
  rm -rf "$DATA/adopt"
  "$ROOT/target/release/focusreg" synth --mesh "$DATA/objects/urdf955.obj" --out "$set" --scenes 1 \
    --seed 955000 --n-min 4 --n-max 20 --labels >/dev/null
  "$ROOT/target/release/focusreg" train-match-data --set "$set" --out "$crops" --per-scene 1 \
    --model-views "$MODEL_VIEWS" >/dev/null
  sample=$(ls -d "$crops"/*/ | sed -n 1p)
  rm -rf "$GOLDEN_OUT"
  (cd "$ROOT/train" && "$PY" export_match.py --work "$DATA/match-run" --out "$MODELS_OUT" --golden "$GOLDEN_OUT" \
    --sample "${sample%/}" --mesh "$set/models/urdf955.stl")
  # Committed beside the graphs, so that the next run continues this one on any checkout.
  cp "$DIR/last.pt" "$MODELS_OUT/last.pt"
  echo "adopted $DIR/last.pt into $MODELS_OUT; run: cargo test --release --test learned_match"
  exit 0
fi

[ "$cmd" = run ] || { echo "usage: device_run.sh pack | run OUT [MINUTES] | adopt DIR" >&2; exit 2; }
OUT=$(realpath -m "${2:?usage: device_run.sh run OUT [MINUTES]}")
MINUTES=${3:-6}
PY=${PYTHON:-python3}
BIN="$PACK/focusreg"
[ -x "$BIN" ] || { echo "no $BIN: run 'train/device_run.sh pack' first (and carry .device)" >&2; exit 2; }
WORK=${WORK:-/tmp/focusreg-device}
if [ "${TINY:-0}" = 1 ]; then
  NT=2; NV=1; SCENES=1; STEPS=${STEPS:-3}; RES="120 90"
else
  NT=${TRAIN_OBJECTS:-400}; NV=${VAL_OBJECTS:-30}; SCENES=${SCENES:-2}; STEPS=${STEPS:-12000}; RES="640 480"
fi
JOBS=${JOBS:-$(nproc)}
mkdir -p "$OUT" "$WORK/match-run"
for f in last.pt training_curve.csv; do  # continue the last run, and its curve
  if [ -f "$PACK/$f" ] && [ ! -f "$WORK/match-run/$f" ]; then cp "$PACK/$f" "$WORK/match-run/$f"; fi
done
t0=$(date +%s)

# One object's crops: its own set folder, so that the jobs share nothing.
crops() {  # split id per-scene
  local split=$1 id=$2 per=$3 set="$WORK/sets/$1/$2"
  export RAYON_NUM_THREADS=1  # one job per core already
  [ -f "$WORK/match/$split/.done-$id" ] && return 0
  "$BIN" synth --mesh "$PACK/objects/urdf$id.obj" --out "$set" --scenes "$SCENES" --seed $((1000 * 10#$id)) \
    --res $RES --n-min 4 --n-max 20 --labels >/dev/null 2>&1 || { echo "synth failed for urdf$id"; return 0; }
  "$BIN" train-match-data --set "$set" --out "$WORK/match/$split" --per-scene "$per" --model-views "$MODEL_VIEWS" \
    >/dev/null 2>&1 \
    || echo "crops failed for urdf$id"
  touch "$WORK/match/$split/.done-$id"
}
export -f crops
export BIN PACK WORK SCENES RES MODEL_VIEWS
mkdir -p "$WORK/match/train" "$WORK/match/val"
seq -f '%03g' 950 $((950 + NV - 1)) | xargs -P "$JOBS" -I{} bash -c 'crops val {} 4'
seq -f '%03g' 0 $((NT - 1)) | xargs -P "$JOBS" -I{} bash -c 'crops train {} 3'
ntrain=$(find "$WORK/match/train" -mindepth 1 -maxdepth 1 -type d | wc -l)
nval=$(find "$WORK/match/val" -mindepth 1 -maxdepth 1 -type d | wc -l)
echo "crops: $ntrain train, $nval val in $(( $(date +%s) - t0 )) s"
[ "$ntrain" -gt 0 ] && [ "$nval" -gt 0 ] || { echo "no crops were made" >&2; exit 1; }

left=$(python3 -c "print(max(0.5, $MINUTES - ($(date +%s) - $t0) / 60 - 1.0))")
(cd "$ROOT/train" && "$PY" train_match.py --data "$WORK/match" --work "$WORK/match-run" --steps "$STEPS" \
  --device auto --minutes "$left" --threads "$JOBS") 2>&1 | tee "$OUT/train.log"
# The checkpoint first: a failed export (its parity check) must not lose the training.
cp "$WORK/match-run/last.pt" "$OUT/"
val=$(ls -d "$WORK"/match/val/*/ | sed -n 1p)
mesh=$(ls "$WORK"/sets/val/*/models/*.stl | sed -n 1p)
(cd "$ROOT/train" && "$PY" export_match.py --work "$WORK/match-run" --out "$OUT/match" --golden "$WORK/golden" \
  --sample "${val%/}" --mesh "$mesh") 2>&1 | tail -10
echo "done in $(( $(date +%s) - t0 )) s: $OUT"

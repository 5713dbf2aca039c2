#!/usr/bin/env bash
# One command from nothing to the shipped focusing network:
#   train/run.sh [DATA]      (default DATA=./train-data, git-ignored)
# 1. a Python venv with the pinned training requirements (train/requirements.txt);
# 2. training objects from the pybullet wheel and simulated bins (train/build_data.sh);
# 3. training, resumable: re-running continues from DATA/run/last.pt (train/train.py);
# 4. export to models/focus/ and golden parity data to tests/data/focus_golden/ (train/export.py).
set -euo pipefail
. "$(dirname "$0")/env.sh"
FOCUSREG_BIN="$BIN" "$ROOT/train/build_data.sh" "$DATA" 0 400 950 30
"$VENV/bin/python" "$ROOT/train/train.py" --data "$DATA/samples" --work "$DATA/run"
# Golden parity sample: a small bin of a validation object (never trained on).
GOLD_SET="$DATA/golden-set"
rm -rf "$GOLD_SET" "$DATA/golden-samples"
"$BIN" synth --mesh "$DATA/objects/urdf975.obj" --out "$GOLD_SET" --scenes 1 --seed 4242 --res 200 150 \
  --n-min 5 --n-max 5 --labels
"$BIN" train-data --set "$GOLD_SET" --out "$DATA/golden-samples"
G="$ROOT/tests/data/focus_golden"
rm -rf "$G" && mkdir -p "$G"
cp "$DATA"/golden-samples/*/{scene_,model_}*.npy "$G/"
cp "$GOLD_SET/scenes/urdf975_000/scene.ply" "$G/scene.ply"
cp "$GOLD_SET/models/urdf975.stl" "$G/model.stl"
(cd "$ROOT/train" && "$VENV/bin/python" export.py --work "$DATA/run" --out "$ROOT/models/focus" --golden "$G")
echo "exported to $ROOT/models/focus; run: cargo test --release --test learned_focus"

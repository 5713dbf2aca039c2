#!/usr/bin/env bash
# One command from nothing to the shipped matching network:
#   train/run_match.sh [DATA]      (default DATA=./train-data, git-ignored; shares the focusing data)
# 1. the venv and the simulated bins of train/run.sh (built if missing);
# 2. one proposal crop per sample, 3 per training scene and 4 per validation scene, centers
#    jittered by 0.05 diameters per axis (focusreg train-match-data);
# 3. training, resumable: re-running continues from DATA/match-run/last.pt (train/train_match.py);
# 4. export to models/match/ and golden parity data to tests/data/match_golden/ (train/export_match.py).
set -euo pipefail
. "$(dirname "$0")/env.sh"
[ -d "$DATA/sets/train" ] || FOCUSREG_BIN="$BIN" "$ROOT/train/build_data.sh" "$DATA" 0 400 950 30
VIEWS=$(cd "$ROOT/train" && python3 -c 'import config; print(config.MATCH["network"].get("model_views", 0))')
"$BIN" train-match-data --set "$DATA/sets/train" --out "$DATA/match/train" --per-scene 3 --model-views "$VIEWS"
"$BIN" train-match-data --set "$DATA/sets/val" --out "$DATA/match/val" --per-scene 4 --model-views "$VIEWS"
"$VENV/bin/python" "$ROOT/train/train_match.py" --data "$DATA/match" --work "$DATA/match-run" \
  --steps "${STEPS:-12000}"
# Golden parity sample: a small crop of a validation object (never trained on).
G="$ROOT/tests/data/match_golden"
rm -rf "$G"
(cd "$ROOT/train" && "$VENV/bin/python" export_match.py --work "$DATA/match-run" --out "$ROOT/models/match" \
  --golden "$G" --sample "$DATA/match/val/val__urdf955_000__0" --mesh "$DATA/sets/val/models/urdf955.stl")
echo "exported to $ROOT/models/match; run: cargo test --release --test learned_match"

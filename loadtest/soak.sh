#!/usr/bin/env bash
# Bounded soak: open-loop constant rate against a fresh local server for a fixed time, sampling
# the server's resident memory from /metrics, then the growth after warm-up and lost requests.
#
#   loadtest/soak.sh SET OBJECT [OUT_DIR]      e.g. loadtest/soak.sh ../shared/bench/dev hex_nut_M16
#
# $RATE requests/s (default 0.5) for $DURATION_S seconds (default 600), memory every
# $EVERY_S s (default 10); extra server flags in $SERVE_ARGS. Writes OUT_DIR/soak.csv (the
# level) and OUT_DIR/soak_rss.csv (t_s, rss_bytes). The CI version is tests/loadtest.rs
# (30 s).
set -euo pipefail
SET=${1:?usage: soak.sh SET OBJECT [OUT_DIR]}
OBJ=${2:?usage: soak.sh SET OBJECT [OUT_DIR]}
OUT=${3:-loadtest/out}
RATE=${RATE:-0.5}
DURATION_S=${DURATION_S:-600}
EVERY_S=${EVERY_S:-10}
BIN=${FOCUSREG_BIN:-target/release/focusreg}
mkdir -p "$OUT"
. "$(dirname "$0")/lib.sh"
serve_model "$SET" "$OBJ"
requests=$(python3 -c "import math; print(math.ceil($RATE * $DURATION_S))")
echo "== soak: $RATE req/s for $DURATION_S s ($requests requests)"
load_scenes "$SET" "$OBJ" \
  --rate "$RATE" --requests "$requests" --duration-s "$DURATION_S" --csv "$OUT/soak.csv" \
  --rss-csv "$OUT/soak_rss.csv" --rss-every-s "$EVERY_S"

#!/usr/bin/env bash
# Closed-loop concurrency sweep against a fresh local server, once per batching setting, in one
# run (so both settings see the same machine conditions), plus the PNG of both.
#
#   loadtest/sweep.sh SET OBJECT [OUT_DIR]      e.g. loadtest/sweep.sh ../shared/bench/dev hex_nut_M16
#
# Starts `focusreg serve` on free ports with an empty data dir (extra flags: $SERVE_ARGS),
# uploads SET/models/OBJECT.stl, then runs `focusreg load` over the scenes SET/scenes/OBJECT_*
# at the concurrency levels in $LEVELS (default 1,2,4,8,16) with $REQUESTS requests per level,
# first with --max-batch-size 1, then with the dynamic batcher ($BATCH, default 8). Writes
# OUT_DIR/batch1.csv, OUT_DIR/batch$BATCH.csv and OUT_DIR/sweep.png. Bounded: every level
# stops after $REQUESTS requests or 300 s; each request's deadline is $TIMEOUT_MS (default
# 120000, so that a loaded machine's long queues at 16 clients show as latency, not as errors).
set -euo pipefail
SET=${1:?usage: sweep.sh SET OBJECT [OUT_DIR]}
OBJ=${2:?usage: sweep.sh SET OBJECT [OUT_DIR]}
OUT=${3:-loadtest/out}
LEVELS=${LEVELS:-1,2,4,8,16}
REQUESTS=${REQUESTS:-24}
BATCH=${BATCH:-8}
TIMEOUT_MS=${TIMEOUT_MS:-120000}
BIN=${FOCUSREG_BIN:-target/release/focusreg}
mkdir -p "$OUT"

. "$(dirname "$0")/lib.sh"

run_one() {
  local batch=$1
  # shellcheck disable=SC2086 # $SERVE_ARGS is a list of flags
  start_server --max-batch-size "$batch" ${SERVE_ARGS:-}
  trap 'kill $pid 2>/dev/null || true; rm -rf "$data"' RETURN
  upload_model "$SET" "$OBJ"
  echo "== max batch size $batch"
  "$BIN" load --server "http://$grpc" --http "http://$http" --model "$OBJ" --set "$SET" --object "$OBJ" \
    --concurrency "$LEVELS" --requests "$REQUESTS" --duration-s 300 --timeout-ms "$TIMEOUT_MS" --csv "$OUT/batch$batch.csv"
  kill "$pid"; wait "$pid" 2>/dev/null || true
}

run_one 1
run_one "$BATCH"
"$BIN" load-plot "$OUT/batch1.csv" "$OUT/batch$BATCH.csv" --out "$OUT/sweep.png"

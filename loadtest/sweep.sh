#!/usr/bin/env bash
# Closed-loop concurrency sweep against a fresh local server, and its PNG.
#
#   loadtest/sweep.sh SET OBJECT [OUT_DIR]      e.g. loadtest/sweep.sh ../shared/bench/dev hex_nut_M16
#
# Starts `focusreg serve` on free ports with an empty data dir (extra flags: $SERVE_ARGS),
# uploads SET/models/OBJECT.stl, then runs `focusreg load` over the scenes SET/scenes/OBJECT_*
# at the concurrency levels in $LEVELS (default 1,2,4,8,16) with $REQUESTS requests per level.
# Each level reports, beside throughput and latency, the server's CPU seconds per request and
# the share of the CPU ceiling (cores / CPU-seconds per request) it reached. Writes
# OUT_DIR/sweep.csv and OUT_DIR/sweep.png. Bounded: every level stops after $REQUESTS requests
# or 300 s; each request's deadline is $TIMEOUT_MS (default 120000, so that a loaded machine's
# long queues at 16 clients show as latency, not as errors).
set -euo pipefail
SET=${1:?usage: sweep.sh SET OBJECT [OUT_DIR]}
OBJ=${2:?usage: sweep.sh SET OBJECT [OUT_DIR]}
OUT=${3:-loadtest/out}
LEVELS=${LEVELS:-1,2,4,8,16}
REQUESTS=${REQUESTS:-24}
TIMEOUT_MS=${TIMEOUT_MS:-120000}
BIN=${FOCUSREG_BIN:-target/release/focusreg}
mkdir -p "$OUT"
. "$(dirname "$0")/lib.sh"
serve_model "$SET" "$OBJ"
load_scenes "$SET" "$OBJ" \
  --concurrency "$LEVELS" --requests "$REQUESTS" --duration-s 300 --timeout-ms "$TIMEOUT_MS" --csv "$OUT/sweep.csv"
"$BIN" load-plot "$OUT/sweep.csv" --out "$OUT/sweep.png"

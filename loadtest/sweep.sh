#!/usr/bin/env bash
# Closed-loop concurrency sweep against a fresh local server, once per batching setting.
#
#   loadtest/sweep.sh SET OBJECT [OUT_DIR]      e.g. loadtest/sweep.sh ../shared/bench/dev hex_nut_M16
#
# Starts `focusreg serve` on free ports with an empty data dir, uploads SET/models/OBJECT.stl,
# then runs `focusreg load` over the scenes SET/scenes/OBJECT_* at the concurrency levels in
# $LEVELS (default 1,2,4,8) with $REQUESTS requests per level, first with --max-batch-size 1,
# then with the dynamic batcher ($BATCH, default 8). Writes OUT_DIR/batch1.csv and
# OUT_DIR/batch$BATCH.csv. Bounded: every level stops after $REQUESTS requests or 300 s.
set -euo pipefail
SET=${1:?usage: sweep.sh SET OBJECT [OUT_DIR]}
OBJ=${2:?usage: sweep.sh SET OBJECT [OUT_DIR]}
OUT=${3:-loadtest/out}
LEVELS=${LEVELS:-1,2,4,8}
REQUESTS=${REQUESTS:-24}
BATCH=${BATCH:-8}
BIN=${FOCUSREG_BIN:-target/release/focusreg}
mkdir -p "$OUT"
scenes=("$SET"/scenes/"$OBJ"_*/scene.ply)

run_one() {
  local batch=$1 data log pid http grpc
  data=$(mktemp -d); log=$(mktemp)
  "$BIN" serve --http-addr 127.0.0.1:0 --grpc-addr 127.0.0.1:0 --data-dir "$data" \
    --max-batch-size "$batch" >"$log" 2>"$log.err" &
  pid=$!
  trap 'kill $pid 2>/dev/null || true; rm -rf "$data"' RETURN
  for _ in $(seq 100); do grep -q "listening" "$log" && break; sleep 0.2; done
  http=$(sed -n 's/.*http=\([^ ]*\).*/\1/p' "$log"); grpc=$(sed -n 's/.*grpc=\([^ ]*\).*/\1/p' "$log")
  for _ in $(seq 300); do curl -sf "http://$http/readyz" >/dev/null && break; sleep 0.2; done
  curl -sf -X PUT --data-binary @"$SET/models/$OBJ.stl" "http://$http/v1/models/$OBJ" >/dev/null
  for _ in $(seq 300); do curl -sf "http://$http/v1/models/$OBJ" | grep -q '"status":"ready"' && break; sleep 0.2; done
  echo "== max batch size $batch"
  "$BIN" load --server "http://$grpc" --http "http://$http" --model "$OBJ" --scenes "${scenes[@]}" \
    --concurrency "$LEVELS" --requests "$REQUESTS" --duration-s 300 --csv "$OUT/batch$batch.csv"
  kill "$pid"; wait "$pid" 2>/dev/null || true
}

run_one 1
run_one "$BATCH"

#!/usr/bin/env bash
# Throughput against the CPU ceiling, closed then open loop, on one fresh local server:
#
#   loadtest/throughput.sh SET OBJECT [OUT_DIR]   e.g. loadtest/throughput.sh ../shared/bench/dev hex_nut_M16
#
# 1. Closed loop: $CLIENTS clients (default 8) send $CLOSED_REQUESTS requests (default 32) over
#    the scenes SET/scenes/OBJECT_*; the server's CPU seconds per request give its ceiling
#    (cores / CPU-s per request) and the share of it the clients reached.
# 2. Open loop at $LOAD (default 0.7) times that ceiling, $OPEN_REQUESTS requests (default 150),
#    latency from each request's scheduled time: p50, p99, and what was not answered. $RATE
#    (req/s) fixes the open-loop rate instead, so that two builds compared alternately meet the
#    same load (each run's own ceiling varies by several percent on the same build).
# Prints both checks of issue 20 (share >= 90 %; p99 <= 3 x p50 with nothing dropped) and writes
# OUT_DIR/closed.csv, OUT_DIR/open.csv. Extra server flags in $SERVE_ARGS.
set -euo pipefail
SET=${1:?usage: throughput.sh SET OBJECT [OUT_DIR]}
OBJ=${2:?usage: throughput.sh SET OBJECT [OUT_DIR]}
OUT=${3:-loadtest/out}
CLIENTS=${CLIENTS:-8}
CLOSED_REQUESTS=${CLOSED_REQUESTS:-32}
OPEN_REQUESTS=${OPEN_REQUESTS:-150}
LOAD=${LOAD:-0.7}
TIMEOUT_MS=${TIMEOUT_MS:-120000}
BIN=${FOCUSREG_BIN:-target/release/focusreg}
mkdir -p "$OUT"
. "$(dirname "$0")/lib.sh"
serve_model "$SET" "$OBJ"
# The value of column $2 in the first data row of csv $1.
col() { python3 -c "import csv,sys; print(next(csv.DictReader(open(sys.argv[1])))[sys.argv[2]])" "$1" "$2"; }

echo "== closed loop: $CLIENTS clients, $CLOSED_REQUESTS requests"
load_scenes "$SET" "$OBJ" --timeout-ms "$TIMEOUT_MS" --concurrency "$CLIENTS" --requests "$CLOSED_REQUESTS" --duration-s 600 --csv "$OUT/closed.csv"
ceiling=$(col "$OUT/closed.csv" cpu_ceiling_rps)
share=$(col "$OUT/closed.csv" ceiling_share)
rate=${RATE:-$(python3 -c "print(round($LOAD * $ceiling, 3))")}

echo "== open loop: $rate req/s (the ceiling: $ceiling req/s), $OPEN_REQUESTS requests"
load_scenes "$SET" "$OBJ" --timeout-ms "$TIMEOUT_MS" --rate "$rate" --requests "$OPEN_REQUESTS" --duration-s 1800 --csv "$OUT/open.csv"

python3 - "$OUT/open.csv" "$share" "$ceiling" "$rate" <<'EOF'
import csv, sys
row = next(csv.DictReader(open(sys.argv[1])))
share, ceiling, rate = float(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
sent, ok = int(row["sent"]), int(row["ok"])
p50, p99 = float(row["p50_ms"]), float(row["p99_ms"])
print(f"closed loop: {100 * share:.0f}% of the CPU ceiling ({ceiling:.3f} req/s)"
      f" -> {'met' if share >= 0.9 else 'NOT met'} (>= 90%)")
print(f"open loop at {rate:.3f} req/s: {ok} of {sent} answered, p50 {p50:.0f} ms, p99 {p99:.0f} ms,"
      f" p99/p50 {p99 / p50:.2f} -> {'met' if ok == sent and p99 <= 3 * p50 else 'NOT met'}"
      " (p99 <= 3 x p50, nothing dropped)")
EOF

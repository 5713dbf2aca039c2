# Shared by sweep.sh and soak.sh (sourced): a fresh local server and the model upload.

# start_server [serve flags...]: starts `focusreg serve` on free ports over an empty data dir
# and waits until it is ready; sets $pid, $http, $grpc, $data. $BIN is the binary.
start_server() {
  data=$(mktemp -d); local log; log=$(mktemp)
  "$BIN" serve --http-addr 127.0.0.1:0 --grpc-addr 127.0.0.1:0 --data-dir "$data" "$@" \
    >"$log" 2>"$log.err" &
  pid=$!
  for _ in $(seq 100); do grep -q "listening" "$log" && break; sleep 0.2; done
  http=$(sed -n 's/.*http=\([^ ]*\).*/\1/p' "$log"); grpc=$(sed -n 's/.*grpc=\([^ ]*\).*/\1/p' "$log")
  for _ in $(seq 300); do curl -sf "http://$http/readyz" >/dev/null && break; sleep 0.2; done
}

# upload_model SET OBJECT: uploads SET/models/OBJECT.stl over HTTP and waits until it is ready.
upload_model() {
  curl -sf -X PUT --data-binary @"$1/models/$2.stl" "http://$http/v1/models/$2" >/dev/null
  for _ in $(seq 300); do curl -sf "http://$http/v1/models/$2" | grep -q '"status":"ready"' && break; sleep 0.2; done
}

# serve_model SET OBJECT: a fresh server (flags from $SERVE_ARGS) with SET's OBJECT uploaded,
# stopped and its data dir removed when the script exits.
serve_model() {
  # shellcheck disable=SC2086 # $SERVE_ARGS is a list of flags
  start_server ${SERVE_ARGS:-}
  trap 'kill $pid 2>/dev/null || true; rm -rf "$data"' EXIT
  upload_model "$1" "$2"
}

# load_scenes SET OBJECT [load flags...]: `focusreg load` against that server over SET's
# scenes of OBJECT.
load_scenes() {
  local set=$1 obj=$2; shift 2
  "$BIN" load --server "http://$grpc" --http "http://$http" --model "$obj" --set "$set" --object "$obj" "$@"
}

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

#!/usr/bin/env bash
# Builds the libFuzzer targets on stable Rust and runs each for a bounded time on its committed
# seed corpus (fuzz/corpus/<target>/, never modified: new inputs go to target/fuzz-corpus/).
#
# Stable works because this sets the instrumentation flags cargo-fuzz sets with
# `--sanitizer none` (SanitizerCoverage: coverage-guided, no AddressSanitizer, which needs
# nightly) and builds for the host triple explicitly, so build scripts and proc macros stay
# uninstrumented. `cargo fuzz run TARGET` (cargo-fuzz installed, any toolchain) uses the same
# crate.
#
#   fuzz/run.sh                 every target, FUZZ_SECONDS (default 20) each
#   fuzz/run.sh read_ply        one target
# A crash fails the script and leaves its input in fuzz/artifacts/<target>/.
set -euo pipefail
cd "$(dirname "$0")"
SECONDS_EACH="${FUZZ_SECONDS:-20}"
TRIPLE="$(rustc -vV | sed -n 's/^host: //p')"
TARGETS=(read_ply read_stl read_obj read_pcd read_xyz read_any scene_request model_upload)
if [ "$#" -gt 0 ]; then TARGETS=("$@"); fi

export RUSTFLAGS="--cfg fuzzing -Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares -Cdebug-assertions -Coverflow-checks"
t0=$(date +%s)
cargo build --locked --target "$TRIPLE" --bins
echo "fuzz: build took $(( $(date +%s) - t0 )) s"

for t in "${TARGETS[@]}"; do
  work="target/fuzz-corpus/$t"
  mkdir -p "$work" "artifacts/$t"
  echo "fuzz: $t for ${SECONDS_EACH}s"
  status=0
  "target/$TRIPLE/debug/$t" -max_total_time="$SECONDS_EACH" -timeout=10 -rss_limit_mb=2048 \
    -max_len=65536 -print_final_stats=1 -artifact_prefix="artifacts/$t/" "$work" "corpus/$t" \
    > "target/$t.log" 2>&1 || status=$?
  grep -E "^(#[0-9]+[[:space:]]+DONE|stat::number_of_executed_units|stat::peak_rss_mb)" "target/$t.log" || true
  if [ "$status" -ne 0 ]; then
    tail -n 40 "target/$t.log" >&2
    echo "fuzz: $t FAILED (exit $status); inputs in fuzz/artifacts/$t/" >&2
    exit 1
  fi
done
echo "fuzz: all ${#TARGETS[@]} targets ran ${SECONDS_EACH}s each without a crash ($(( $(date +%s) - t0 )) s in all)"

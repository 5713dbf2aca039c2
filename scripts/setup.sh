#!/usr/bin/env bash
# Installs what focusreg needs beyond the Rust toolchain, idempotently:
#   * the ONNX Runtime shared library (from the PyPI wheel onnxruntime==$ORT_VERSION; only the .so
#     is extracted into .ort/lib, no Python is needed at run time);
#   * protoc is not needed: the build uses the vendored binary of the protoc-bin-vendored crate;
#   * a C++ compiler for fuzz/run.sh (libfuzzer-sys builds libFuzzer from source), from apt when
#     missing and running as root.
# Re-running it is cheap: every step checks first.
set -euo pipefail
ORT_VERSION="${ORT_VERSION:-1.31.1}"
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
DEST="$ROOT/.ort/lib"
LIB="$DEST/libonnxruntime.so.$ORT_VERSION"

if [ -f "$LIB" ] && [ -L "$DEST/libonnxruntime.so" ]; then
  echo "setup: onnxruntime $ORT_VERSION already in $DEST"
else
  command -v python3 >/dev/null || { echo "setup: python3 is needed to fetch the onnxruntime wheel" >&2; exit 1; }
  TMP="$(mktemp -d)"; trap 'rm -rf "$TMP"' EXIT
  echo "setup: fetching onnxruntime==$ORT_VERSION wheel"
  python3 -m pip download -q --no-deps --only-binary=:all: "onnxruntime==$ORT_VERSION" -d "$TMP"
  mkdir -p "$DEST"
  python3 - "$TMP" "$DEST" <<'PY'
import glob, os, sys, zipfile
tmp, dest = sys.argv[1:]
whl = glob.glob(os.path.join(tmp, "onnxruntime-*.whl"))[0]
with zipfile.ZipFile(whl) as z:
    for n in z.namelist():
        if os.path.basename(n).startswith("libonnxruntime.so"):
            p = os.path.join(dest, os.path.basename(n))
            with open(p + ".part", "wb") as f:
                f.write(z.read(n))
            os.chmod(p + ".part", 0o755)
            os.replace(p + ".part", p)
PY
  ln -sf "libonnxruntime.so.$ORT_VERSION" "$DEST/libonnxruntime.so"
  echo "setup: installed $LIB"
fi

if command -v c++ >/dev/null; then
  echo "setup: c++ compiler present"
elif [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "setup: installing g++ (libFuzzer for fuzz/run.sh)"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq g++ >/dev/null
else
  echo "setup: no C++ compiler; fuzz/run.sh needs one (apt-get install g++)" >&2
fi

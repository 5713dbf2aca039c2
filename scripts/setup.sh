#!/usr/bin/env bash
# Installs what focusreg needs beyond the Rust toolchain, idempotently:
#   * the ONNX Runtime shared library (from the PyPI wheel onnxruntime==$ORT_VERSION; only the .so
#     is extracted into .ort/lib, no Python is needed at run time);
#   * protoc is not needed: build.rs compiles proto/ with protox (pure Rust);
#   * PostgreSQL from apt, started on loopback with the user and database of the shared-registry
#     tests (as root);
#   * for the viewer's browser test (tests/viewer_browser.rs): Debian chromium + chromium-driver
#     (apt, as root or through sudo) and playwright-core (npm ci from tests/browser/package-lock.json;
#     nodejs + npm from apt when missing and running as root);
#   * pip for python3 (apt python3-pip when missing, as root), only to download the wheel above.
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
  if ! python3 -m pip --version >/dev/null 2>&1; then
    # Debian's python3 ships without pip; the wheel is fetched with it, nothing is installed.
    [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null \
      || { echo "setup: python3 has no pip (apt-get install python3-pip)" >&2; exit 1; }
    echo "setup: installing python3-pip (apt)"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-pip >/dev/null
  fi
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

# Browser test: headless Chromium from Debian, driven by playwright-core.
if [ -x /usr/bin/chromium ]; then
  echo "setup: chromium already installed"
else
  SUDO=""
  if [ "$(id -u)" != 0 ]; then
    command -v sudo >/dev/null || { echo "setup: installing chromium needs root or sudo" >&2; exit 1; }
    SUDO="sudo"
  fi
  echo "setup: installing chromium and chromium-driver (apt)"
  $SUDO apt-get update -qq
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null
fi
BROWSER="$ROOT/tests/browser"
if [ -f "$BROWSER/node_modules/.package-lock.json" ] && cmp -s <(sed -n '/"node_modules/,$p' "$BROWSER/package-lock.json") \
     <(sed -n '/"node_modules/,$p' "$BROWSER/node_modules/.package-lock.json"); then
  echo "setup: tests/browser node modules up to date"
else
  if ! command -v npm >/dev/null; then
    [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null \
      || { echo "setup: npm (Node 18+) is needed for the browser test" >&2; exit 1; }
    echo "setup: installing nodejs (apt)"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq nodejs >/dev/null
    # NodeSource's nodejs carries npm (and conflicts with Debian's); Debian's needs the package.
    command -v npm >/dev/null || DEBIAN_FRONTEND=noninteractive apt-get install -y -qq npm >/dev/null
  fi
  echo "setup: npm ci in tests/browser"
  (cd "$BROWSER" && npm ci --no-audit --no-fund --loglevel=error)
fi

# PostgreSQL on loopback, for the shared-store tests (they read FOCUSREG_TEST_PG_URL, which
# .ci/run sets to postgres://focusreg:focusreg@127.0.0.1:5432/focusreg_test): the Debian
# package, its cluster started, a user and a database. Needs root (CI runs as root); skipped
# with a note otherwise, or when FOCUSREG_SETUP_PG=0.
if [ "${FOCUSREG_SETUP_PG:-1}" != 1 ]; then
  echo "setup: PostgreSQL skipped (FOCUSREG_SETUP_PG=${FOCUSREG_SETUP_PG})"
elif [ "$(id -u)" != 0 ]; then
  echo "setup: not root, PostgreSQL not set up (the shared-store tests skip unless FOCUSREG_TEST_PG_URL is set)"
else
  if ! command -v pg_ctlcluster >/dev/null || ! ls /usr/lib/postgresql/*/bin/postgres >/dev/null 2>&1; then
    echo "setup: installing postgresql"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql >/dev/null
  fi
  PG_VER="$(ls /usr/lib/postgresql | sort -V | tail -1)"
  if ! pg_lsclusters -h | awk -v v="$PG_VER" '$1 == v && $2 == "main"' | grep -q .; then
    pg_createcluster "$PG_VER" main >/dev/null
  fi
  if ! pg_lsclusters -h | awk -v v="$PG_VER" '$1 == v && $2 == "main" && $4 == "online"' | grep -q .; then
    pg_ctlcluster "$PG_VER" main start
  fi
  for _ in $(seq 50); do runuser -u postgres -- pg_isready -q -h 127.0.0.1 && break; sleep 0.2; done
  psql_pg() { (cd / && runuser -u postgres -- psql -v ON_ERROR_STOP=1 -qtAc "$1"); }
  if [ "$(psql_pg "SELECT 1 FROM pg_roles WHERE rolname = 'focusreg'")" != 1 ]; then
    psql_pg "CREATE ROLE focusreg LOGIN PASSWORD 'focusreg'"
  fi
  if [ "$(psql_pg "SELECT 1 FROM pg_database WHERE datname = 'focusreg_test'")" != 1 ]; then
    psql_pg "CREATE DATABASE focusreg_test OWNER focusreg"
  fi
  echo "setup: PostgreSQL $PG_VER on 127.0.0.1:5432, database focusreg_test (user focusreg)"
fi

if command -v c++ >/dev/null; then
  echo "setup: c++ compiler present"
elif [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "setup: installing g++ (libFuzzer for fuzz/run.sh)"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq g++ >/dev/null
else
  echo "setup: no C++ compiler; fuzz/run.sh needs one (apt-get install g++)" >&2
fi

# Interoperability checkers: promtool (Debian's prometheus package; the service it installs is
# not started) and openapi-spec-validator in a virtual environment of its own.
if command -v promtool >/dev/null; then
  echo "setup: promtool present"
elif [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "setup: installing prometheus (apt; for promtool)"
  apt-get update -qq
  # policy-rc.d: install without starting the Prometheus service.
  printf '#!/bin/sh\nexit 101\n' > /usr/sbin/policy-rc.d && chmod +x /usr/sbin/policy-rc.d
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends prometheus >/dev/null
  rm -f /usr/sbin/policy-rc.d
else
  echo "setup: promtool missing (apt-get install prometheus); tests/service_interop.rs needs it" >&2
fi
TOOLS="$ROOT/.venv-tools"
if [ -x "$TOOLS/bin/openapi-spec-validator" ]; then
  echo "setup: openapi-spec-validator present"
else
  if ! python3 -m venv "$TOOLS" 2>/dev/null; then
    [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null \
      || { echo "setup: python3-venv is needed (apt-get install python3-venv)" >&2; exit 1; }
    echo "setup: installing python3-venv (apt)"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv >/dev/null
    python3 -m venv "$TOOLS"
  fi
  echo "setup: installing openapi-spec-validator into .venv-tools"
  "$TOOLS/bin/pip" install -q --disable-pip-version-check "openapi-spec-validator==0.9.0"
fi
# The Python client (clients/python), built from this checkout's proto into its own venv:
# tests/python_client.rs runs its example against a real server. Rebuilt when the proto or the
# client changed since the last install.
CLIENT="$ROOT/.venv-client"
STAMP="$(cat "$ROOT/proto/focusreg/v1/registration.proto" "$ROOT"/clients/python/focusreg_client/*.py \
  "$ROOT/clients/python/setup.py" "$ROOT/clients/python/pyproject.toml" | sha256sum | cut -d' ' -f1)"
if [ -x "$CLIENT/bin/python" ] && [ "$(cat "$CLIENT/.stamp" 2>/dev/null)" = "$STAMP" ]; then
  echo "setup: Python client present"
else
  echo "setup: installing the Python client (clients/python) into .venv-client"
  rm -rf "$CLIENT" "$ROOT/clients/python/build"
  python3 -m venv "$CLIENT"
  "$CLIENT/bin/pip" install -q --disable-pip-version-check "$ROOT/clients/python"
  rm -rf "$ROOT/clients/python/build" "$ROOT"/clients/python/*.egg-info
  echo "$STAMP" > "$CLIENT/.stamp"
fi

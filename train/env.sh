# Sourced by run.sh and run_match.sh: ROOT, DATA (argument 1, default ./train-data), the
# training venv VENV with the pinned requirements, and BIN, a release build of focusreg.
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DATA="$(realpath -m "${1:-$ROOT/train-data}")"
VENV="${FOCUSREG_TRAIN_VENV:-$DATA/venv}"
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q -r "$ROOT/train/requirements.txt"
fi
(cd "$ROOT" && cargo build --release)
BIN="$ROOT/target/release/focusreg"

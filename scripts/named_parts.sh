#!/usr/bin/env bash
# The mixed bins with their other parts named in every request: for each target part of a set
# made by scripts/hard_sets.sh, `focusreg bench --also-model` on that part's scenes with the two
# parts mixed into them (read from the scenes' gt.json), scoring only the target's poses.
#
#   scripts/named_parts.sh SET PARTS_DIR OUT_DIR   e.g. scripts/named_parts.sh /tmp/hard/eval/mixed /tmp/hard/parts /tmp/np
#
# PARTS_DIR holds the meshes that are not built-in (NAME.obj): the parts folder hard_sets.sh
# made beside its output (`hard_sets.sh eval /tmp/hard/eval` puts them in /tmp/hard/parts).
# Prints one line per target (TP / FP at the default threshold, poses in scenes without the
# target) and the totals. $FOCUSREG_BIN picks the binary.
set -euo pipefail
SET=${1:?usage: named_parts.sh SET PARTS_DIR OUT_DIR}
PARTS=${2:?usage: named_parts.sh SET PARTS_DIR OUT_DIR}
OUT=${3:?usage: named_parts.sh SET PARTS_DIR OUT_DIR}
BIN=${FOCUSREG_BIN:-target/release/focusreg}
mkdir -p "$OUT"
for target in $(ls "$SET/scenes" | sed 's/_[0-9]*$//' | sort -u); do
  sub="$OUT/sets/$target"
  rm -rf "$sub"; mkdir -p "$sub/scenes"
  ln -sfn "$(realpath "$SET/models")" "$sub/models"
  for s in "$SET/scenes/${target}"_*; do ln -sfn "$(realpath "$s")" "$sub/scenes/"; done
  first=$(ls -d "$SET/scenes/${target}"_* | head -1)
  also=()
  for d in $(python3 -c "import json,sys; print(' '.join(sorted(set(json.load(open(sys.argv[1]))['scene']['distractors']))))" "$first/gt.json"); do
    if [ -f "$PARTS/$d.obj" ]; then also+=(--also-model "$PARTS/$d.obj"); else also+=(--also-model "builtin:$d"); fi
  done
  "$BIN" bench --set "$sub" --pred-out "$OUT/pred/$target" --json "$OUT/$target.json" "${also[@]}" >/dev/null 2>&1
  python3 - "$OUT/$target.json" "$target" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))["eval"]["overall"]
print(f"{sys.argv[2]:<14} TP {d['tp']:>4}  FP {d['fp']:>4}  targets {d['targets']:>4}")
PY
done | tee "$OUT/summary.txt"
awk '{tp += $3; fp += $5; n += $7} END {printf "all            TP %4d  FP %4d  targets %4d\n", tp, fp, n}' "$OUT/summary.txt"

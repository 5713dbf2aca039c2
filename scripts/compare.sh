#!/usr/bin/env bash
# Same-run comparison of this checkout against an earlier build: builds BASE_REV in a git
# worktree (once; reused while its binary exists), then runs `focusreg bench` of both binaries
# alternately on the same sets, ROUNDS times each (base, new, new, base, ...), so that both see
# the same machine conditions, and prints per set the median and p90 time per scene, the
# per-stage medians, the ratios new / base, MF of each, and how many scenes got identical
# predictions, and the median over scenes of each round's per-scene total ratio (new / base),
# whose spread says how far this run's machine let the builds' difference be resolved.
#
#   scripts/compare.sh BASE_REV SET [SET...]     e.g. scripts/compare.sh 1bd8412 ../shared/bench/dev
#
# Environment: ROUNDS (default 2), BENCH_ARGS (extra flags for both, e.g. "--per-object 2"),
# OUT (default target/compare), NEW_BIN (default target/release/focusreg, built if missing),
# BASE_BIN with BASE_MODELS: a binary of BASE_REV built earlier and the networks it was built
# with, used instead of the worktree (no cold build; BASE_REV then only labels the report).
# Writes OUT/<rev>/<set>/<build>-<round>/ (predictions and summary JSON) and OUT/report.txt.
set -euo pipefail
BASE=${1:?usage: compare.sh BASE_REV SET [SET...]}
shift
[ $# -ge 1 ] || { echo "usage: compare.sh BASE_REV SET [SET...]" >&2; exit 2; }
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
ROUNDS=${ROUNDS:-2}
OUT=${OUT:-$ROOT/target/compare}
REV=$(git -C "$ROOT" rev-parse --short "$BASE")
WT="$OUT/worktree-$REV"
NEW_BIN=${NEW_BIN:-$ROOT/target/release/focusreg}
mkdir -p "$OUT"
if [ -n "${BASE_BIN:-}" ]; then
  # The networks go with the binary: without them `auto` would run another method.
  BASE_MODELS=${BASE_MODELS:?compare: with BASE_BIN, BASE_MODELS names the networks that binary uses}
  [ -x "$BASE_BIN" ] || { echo "compare: BASE_BIN $BASE_BIN is not an executable" >&2; exit 2; }
else
  BASE_BIN="$WT/target/release/focusreg"
  BASE_MODELS="$WT/models"
fi
if [ ! -x "$BASE_BIN" ]; then
  [ -d "$WT" ] || git -C "$ROOT" worktree add --detach "$WT" "$REV" >/dev/null
  echo "compare: building $REV in $WT (a cold release build: minutes)"
  (cd "$WT" && cargo build --release --bin focusreg -q)
fi
if [ ! -x "$NEW_BIN" ]; then
  (cd "$ROOT" && cargo build --release --bin focusreg -q)
fi
# A base without its own networks would silently run the geometric method under `auto` and
# compare unlike with unlike (a hand-made base directory holding only a copied binary).
for dir in "$BASE_MODELS" "$ROOT/models"; do
  [ -d "$dir" ] || { echo "compare: $dir is missing: link the networks there (ln -s)" >&2; exit 2; }
done
# Both builds find the same ONNX Runtime library and networks (the base's own models/).
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$ROOT/.ort/lib/libonnxruntime.so}"
runs=()
for set in "$@"; do
  name=$(basename "$set")
  for round in $(seq "$ROUNDS"); do
    # Base first in odd rounds, new first in even ones (ABBA): on a shared machine the run
    # second in a pair was measured up to 10 % faster (or slower) than the first with the
    # same binary in both (BENCHMARKS 37), and a fixed order would credit that to one build.
    order="base new"
    [ $((round % 2)) -eq 0 ] && order="new base"
    for build in $order; do
      bin=$BASE_BIN; models="$BASE_MODELS"
      [ $build = new ] && { bin=$NEW_BIN; models="$ROOT/models"; }
      dir="$OUT/$REV/$name/$build-$round"
      rm -rf "$dir"; mkdir -p "$dir"
      echo "compare: $name round $round $build"
      # shellcheck disable=SC2086 # BENCH_ARGS is a list of flags
      "$bin" bench --set "$set" --pred-out "$dir/pred" --json "$dir/summary.json" --models-dir "$models" \
        ${BENCH_ARGS:-} >"$dir/stdout.txt" 2>"$dir/stderr.txt"
      runs+=("$name:$build:$dir")
    done
  done
done
python3 - "$OUT/report.txt" "$REV" "${runs[@]}" <<'PY'
import glob, json, os, sys
report, rev, runs = sys.argv[1], sys.argv[2], sys.argv[3:]
STAGES = ["preprocess", "focus", "match", "refine", "total"]

def quantile(v, q):
    v = sorted(v)
    return v[min(len(v) - 1, int(q * len(v)))] if v else float("nan")

by = {}
for r in runs:
    name, build, d = r.split(":", 2)
    preds = {}
    for f in sorted(glob.glob(os.path.join(d, "pred", "*.json"))):
        preds[os.path.basename(f)] = json.load(open(f))
    summary = json.load(open(os.path.join(d, "summary.json")))
    by.setdefault(name, {}).setdefault(build, []).append((preds, summary))
lines = [f"same-run comparison against {rev} (alternating, {len(next(iter(by.values()))['base'])} rounds each)", ""]
for name, b in by.items():
    lines.append(f"== {name}")
    stats = {}
    for build, rounds in b.items():
        per_stage = {s: [] for s in STAGES}
        for preds, _ in rounds:
            for p in preds.values():
                for s in STAGES:
                    per_stage[s].append(p.get("timing_ms", {}).get(s, float("nan")))
        mf = [r[1].get("eval", {}).get("MF") for r in rounds]
        stats[build] = {s: (quantile(v, 0.5), quantile(v, 0.9)) for s, v in per_stage.items()}
        stats[build]["MF"] = mf[0]
    lines.append(f"{'stage':12} {'base p50':>10} {'new p50':>10} {'ratio':>7}   {'base p90':>10} {'new p90':>10} {'ratio':>7}")
    for s in STAGES:
        (b50, b90), (n50, n90) = stats["base"][s], stats["new"][s]
        lines.append(f"{s:12} {b50:10.1f} {n50:10.1f} {n50 / b50 if b50 else float('nan'):7.3f}   {b90:10.1f} {n90:10.1f} {n90 / b90 if b90 else float('nan'):7.3f}")
    # Each round's scenes paired: the spread over rounds is the run-to-run noise.
    per_round = []
    for (bp, _), (np_, _) in zip(b["base"], b["new"]):
        # A failed scene has no timing on one side or the other: it pairs with nothing.
        total = lambda pred: pred.get("timing_ms", {}).get("total")
        r = sorted(total(np_[k]) / total(p) for k, p in bp.items() if k in np_ and total(p) and total(np_[k]))
        if r:
            per_round.append(r[len(r) // 2])
    lines.append("per-round median of per-scene total ratios: " + " ".join(f"{x:.3f}" for x in per_round))
    mb, mn = stats["base"]["MF"], stats["new"]["MF"]
    lines.append(f"MF base {100 * mb:.2f}, new {100 * mn:.2f}" if mb is not None and mn is not None else "MF: no ground truth")
    base_preds, new_preds = b["base"][0][0], b["new"][0][0]
    # Poses and confidences: fields one build adds and the other lacks do not count.
    def answer(p):
        return [(i.get("pose"), i.get("confidence")) for i in p.get("instances", [])]
    same = sum(1 for k, p in base_preds.items() if k in new_preds and answer(p) == answer(new_preds[k]))
    lines.append(f"identical poses and confidences: {same} of {len(base_preds)} scenes")
    lines.append("")
text = "\n".join(lines)
print(text)
open(report, "w").write(text + "\n")
PY

#!/usr/bin/env bash
# The hard-case sets of issue 18, made with `focusreg synth` from parts that no bench set holds:
#
#   unseen  one part per bin (5-12 copies)
#   mixed   5-12 copies plus 6-12 copies of two other parts, one a near miss of the target
#   empty   6-12 copies of the two other parts and no copy of the target
#   sensor  mixed, seen by a worse camera: 0.7 mm noise, 0.5 mm depth steps, flying pixels at
#           depth edges, holes at grazing angles
#
#   scripts/hard_sets.sh eval OUT   targets held out for measuring (BENCHMARKS section 13)
#   scripts/hard_sets.sh fit OUT    other targets and seeds: what the confidence is fitted on
#   scripts/hard_sets.sh round OUT  nearly round built-in parts (teeth cut from a gear, a notched
#                                   washer), near misses of their uncut forms: turns to tell apart
#
# The roles share no target part and no seed, so a calibration fitted on `fit` is measured
# on parts it never saw. Needs target/release/focusreg and, for the CGAL meshes,
# scripts/cgal_parts.py (Debian's libcgal-demo, downloaded once into OUT/../parts).
# Environment: SCENES_SCALE multiplies every scene count (default 1).
set -euo pipefail
ROLE=${1:?usage: hard_sets.sh eval|fit|round OUT}
OUT=${2:?usage: hard_sets.sh eval|fit|round OUT}
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
BIN=${FOCUSREG:-$ROOT/target/release/focusreg}
SCALE=${SCENES_SCALE:-1}
PARTS="$(dirname "$OUT")/parts"
python3 "$ROOT/scripts/cgal_parts.py" "$PARTS" >/dev/null
mesh() { case $1 in builtin:*) echo "$1" ;; *) echo "$PARTS/$1.obj" ;; esac; }

# target | near miss | other part
case $ROLE in
  eval)
    SEED=500000
    TARGETS=(
      "builtin:gear_z20|builtin:gear_small|builtin:nut_m20"
      "builtin:nut_m12|builtin:nut_m20|builtin:washer"
      "builtin:screw_m8x40|builtin:screw_m10x30|builtin:cylinder"
      "builtin:tee|builtin:bracket|builtin:box"
      "pinion|builtin:gear_z12|rotor"
      "rotor|pinion|builtin:washer"
      "anchor|coupling|builtin:screw_m10x30"
      "coupling|anchor|builtin:gear_small"
    ) ;;
  fit)
    SEED=700000
    TARGETS=(
      "builtin:gear_z12|builtin:gear_small|builtin:washer"
      "builtin:nut_m20|builtin:hex_prism|builtin:washer"
      "builtin:screw_m10x30|builtin:cylinder|builtin:box"
      "builtin:hex_prism|builtin:nut_m20|builtin:box"
      "dragknob|spool|builtin:cylinder"
      "spool|dragknob|builtin:washer"
      "cgal_part|mech_holes|builtin:box"
      "mech_holes|cgal_part|handle"
      "handle|mech_holes|builtin:screw_m10x30"
    ) ;;
  round)
    SEED=900000
    TARGETS=(
      "builtin:gear_z12_gap|builtin:gear_z12|builtin:washer"
      "builtin:gear_z24_gap2|builtin:gear_small|builtin:nut_m20"
      "builtin:notched_washer|builtin:washer|builtin:hex_prism"
    ) ;;
  *) echo "role: eval, fit or round" >&2; exit 2 ;;
esac

gen() { # set target near other scenes seed extra-args...
  local set=$1 target=$2 near=$3 other=$4 n=$5 seed=$6
  shift 6
  "$BIN" synth --mesh "$(mesh "$target")" --out "$OUT/$set" --set-name "hard-$ROLE-$set" \
    --scenes $(( n * SCALE )) --seed "$seed" "$@" 2>/dev/null | sed "s/^/$set: /"
}
k=0
for t in "${TARGETS[@]}"; do
  IFS='|' read -r target near other <<<"$t"
  d=(--distractor "$(mesh "$near")" --distractor "$(mesh "$other")" --n-distractors-min 6 --n-distractors-max 12)
  s=$(( SEED + 1000 * k ))
  gen unseen "$target" "$near" "$other" 3 "$s" --n-min 5 --n-max 12
  gen mixed "$target" "$near" "$other" 4 $(( s + 100 )) --n-min 5 --n-max 12 "${d[@]}"
  gen empty "$target" "$near" "$other" 2 $(( s + 200 )) --empty "${d[@]}"
  gen sensor "$target" "$near" "$other" 3 $(( s + 300 )) --n-min 5 --n-max 12 "${d[@]}" \
    --noise 0.0007 --quantization 0.0005 --flying-pixels 0.3 --grazing-deg 70
  k=$(( k + 1 ))
done

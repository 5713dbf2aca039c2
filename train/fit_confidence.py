#!/usr/bin/env python3
"""Fits the calibrated confidence: a logistic model of P(pose is right | verification features).

Input: the files `focusreg bench --features-out F.jsonl` writes (one scored prediction per
line: its `evidence` features and whether the scorer found it right). Run the bench with a low
`--min-confidence` (0.02) so that the fit sees the wrong poses the threshold will have to stop.
Hits on barely visible instances (outcome `ignored`) count neither way and are left out.

Output: `models/confidence/calibration.json`, which the build embeds. Dependency-free (plain
Python 3), like the bench's `evaluate.py`: Newton's method with a small ridge penalty.

    scripts/hard_sets.sh fit /tmp/hard/fit
    for s in unseen mixed empty sensor; do
      target/release/focusreg bench --set /tmp/hard/fit/$s --pred-out /tmp/fit/pred-$s \\
        --min-confidence 0.02 --features-out /tmp/fit/$s.jsonl
    done
    python3 train/fit_confidence.py /tmp/fit/*.jsonl --out models/confidence/calibration.json

The fit sets hold parts no bench set holds (scripts/hard_sets.sh), so the calibration is
measured on parts it never saw.
"""

import argparse
import json
import math
import os
import sys

VERSION = 1


def read_rows(paths):
    """Feature rows, labels, row counts per file, and the feature names (taken from the data,
    sorted; the build maps them to its own order and refuses a file whose names differ)."""
    names, xs, ys, sources = None, [], [], {}
    for path in paths:
        n = 0
        with open(path) as f:
            for line in f:
                row = json.loads(line)
                ev = row.get("evidence")
                if row["outcome"] == "ignored" or not ev:
                    continue
                if names is None:
                    names = sorted(ev)
                elif sorted(ev) != names:
                    sys.exit(f"{path}: features {sorted(ev)} differ from {names}")
                xs.append([float(ev[k]) for k in names])
                ys.append(1.0 if row["outcome"] == "hit" else 0.0)
                n += 1
        sources[os.path.basename(path)] = n
    return names, xs, ys, sources


def solve(a, b):
    """Gaussian elimination with partial pivoting: a x = b."""
    n = len(b)
    m = [row[:] + [b[i]] for i, row in enumerate(a)]
    for c in range(n):
        p = max(range(c, n), key=lambda r: abs(m[r][c]))
        m[c], m[p] = m[p], m[c]
        if abs(m[c][c]) < 1e-300:
            raise ValueError("singular system")
        for r in range(n):
            if r != c:
                f = m[r][c] / m[c][c]
                for k in range(c, n + 1):
                    m[r][k] -= f * m[c][k]
    return [m[i][n] / m[i][i] for i in range(n)]


def sigmoid(z):
    return 1.0 / (1.0 + math.exp(-z)) if z >= 0 else math.exp(z) / (1.0 + math.exp(z))


def fit(xs, ys, l2, iterations=50):
    """Ridge-penalised logistic regression (the bias is not penalised). Returns (w, b)."""
    d = len(xs[0])
    theta = [0.0] * (d + 1)  # weights..., bias
    for _ in range(iterations):
        grad = [0.0] * (d + 1)
        hess = [[0.0] * (d + 1) for _ in range(d + 1)]
        for x, y in zip(xs, ys):
            xb = x + [1.0]
            p = sigmoid(sum(t * v for t, v in zip(theta, xb)))
            g, h = p - y, p * (1.0 - p)
            for i in range(d + 1):
                grad[i] += g * xb[i]
                for j in range(d + 1):
                    hess[i][j] += h * xb[i] * xb[j]
        for i in range(d):
            grad[i] += l2 * theta[i]
            hess[i][i] += l2
        step = solve(hess, grad)
        theta = [t - s for t, s in zip(theta, step)]
        if max(abs(s) for s in step) < 1e-9:
            break
    return theta[:d], theta[d]


def report(xs, ys, w, b):
    probs = [sigmoid(b + sum(wi * xi for wi, xi in zip(w, x))) for x in xs]
    print(f"{'confidence':>12} {'poses':>6} {'mean conf':>10} {'precision':>10}")
    for k in range(10):
        lo, hi = k / 10, (k + 1) / 10
        sel = [(p, y) for p, y in zip(probs, ys) if lo <= p < hi or (k == 9 and p == 1.0)]
        if sel:
            mean = sum(p for p, _ in sel) / len(sel)
            prec = sum(y for _, y in sel) / len(sel)
            print(f"{lo:>5.1f}-{hi:<6.1f} {len(sel):>6} {mean:>10.3f} {100 * prec:>10.1f}")
    for t in (0.5, 0.7, 0.9):
        sel = [y for p, y in zip(probs, ys) if p >= t]
        prec = 100 * sum(sel) / len(sel) if sel else float("nan")
        print(f"at >= {t}: {len(sel)} poses, precision {prec:.1f}%, right kept {int(sum(sel))} of {int(sum(ys))}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("features", nargs="+", help="--features-out files of focusreg bench")
    ap.add_argument("--out", required=True, help="calibration file to write")
    ap.add_argument("--l2", type=float, default=1e-2, help="ridge penalty on the weights")
    args = ap.parse_args()
    names, xs, ys, sources = read_rows(args.features)
    if not xs or sum(ys) == 0 or sum(ys) == len(ys):
        sys.exit("need both right and wrong poses to fit on")
    w, b = fit(xs, ys, args.l2)
    report(xs, ys, w, b)
    counts = ", ".join(f"{k}: {v}" for k, v in sources.items())
    doc = {
        "version": VERSION,
        "features": names,
        "weights": [round(v, 6) for v in w],
        "bias": round(b, 6),
        "fitted_on": f"{len(ys)} poses, {int(sum(ys))} right ({counts}); train/fit_confidence.py --l2 {args.l2}",
    }
    with open(args.out, "w") as f:
        json.dump(doc, f, indent=2)
        f.write("\n")
    print(f"wrote {args.out}: weights {doc['weights']}, bias {doc['bias']}")


if __name__ == "__main__":
    main()

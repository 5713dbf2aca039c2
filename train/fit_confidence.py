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

A staged fit keeps a calibration and fits only the weights of new features on top of it:
`--keep models/confidence/calibration.json --free turn_ambiguity`. The kept weights and bias
stay as they are, so poses whose new features are 0 get the same confidence as before (how
the turn ambiguity of nearly round parts was added: BENCHMARKS.md section 36).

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


def fit(xs, ys, l2, iterations=50, kept=None):
    """Ridge-penalised logistic regression (the bias is not penalised). Returns (w, b).

    `kept`: (weights, bias, free indices) for a staged fit: only the free weights move, the
    others and the bias stay at the kept values."""
    d = len(xs[0])
    theta = [0.0] * (d + 1)  # weights..., bias
    free = list(range(d + 1))
    if kept is not None:
        w0, b0, free = kept
        theta = list(w0) + [b0]
        for i in free:
            theta[i] = 0.0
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
        sub = solve([[hess[i][j] for j in free] for i in free], [grad[i] for i in free])
        step = [0.0] * (d + 1)
        for i, s in zip(free, sub):
            step[i] = s
        # Backtracking: a full Newton step overshoots where the kept weights leave most
        # probabilities at 0 or 1 (flat loss, tiny curvature).
        t, before = 1.0, loss(xs, ys, theta, l2)
        while loss(xs, ys, [a - t * s for a, s in zip(theta, step)], l2) > before and t > 1e-6:
            t /= 2
        theta = [a - t * s for a, s in zip(theta, step)]
        if max(abs(t * s) for s in step) < 1e-9:
            break
    return theta[:d], theta[d]


def loss(xs, ys, theta, l2):
    """The penalised negative log-likelihood that `fit` minimises."""
    total = 0.5 * l2 * sum(t * t for t in theta[:-1])
    for x, y in zip(xs, ys):
        z = theta[-1] + sum(t * v for t, v in zip(theta, x))
        # log(1 + e^-z) for y = 1, log(1 + e^z) for y = 0, without overflow.
        m = -z if y else z
        total += max(m, 0.0) + math.log1p(math.exp(-abs(m)))
    return total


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
    ap.add_argument("--keep", help="staged fit: a calibration file whose weights and bias are kept")
    ap.add_argument("--free", default="", help="staged fit: comma-separated features fitted anew")
    args = ap.parse_args()
    names, xs, ys, sources = read_rows(args.features)
    if not xs or sum(ys) == 0 or sum(ys) == len(ys):
        sys.exit("need both right and wrong poses to fit on")
    kept = None
    if args.keep:
        with open(args.keep) as f:
            old = json.load(f)
        free = [n for n in args.free.split(",") if n]
        if not free or any(n not in names for n in free):
            sys.exit(f"--free must name features of the data: {names}")
        weight = dict(zip(old["features"], old["weights"]))
        missing = [n for n in names if n not in weight and n not in free]
        if missing:
            sys.exit(f"{args.keep} has no weight for {missing}: name them in --free")
        w0 = [0.0 if n in free else weight[n] for n in names]
        kept = (w0, old["bias"], [names.index(n) for n in free])
    w, b = fit(xs, ys, args.l2, kept=kept)
    report(xs, ys, w, b)
    counts = ", ".join(f"{k}: {v}" for k, v in sources.items())
    doc = {
        "version": VERSION,
        "features": names,
        "weights": [round(v, 6) for v in w],
        "bias": round(b, 6),
        "fitted_on": f"{len(ys)} poses, {int(sum(ys))} right ({counts}); train/fit_confidence.py --l2 {args.l2}"
        + (f" --keep ({old['fitted_on']}) --free {args.free}" if args.keep else ""),
    }
    with open(args.out, "w") as f:
        json.dump(doc, f, indent=2)
        f.write("\n")
    print(f"wrote {args.out}: weights {doc['weights']}, bias {doc['bias']}")


if __name__ == "__main__":
    main()

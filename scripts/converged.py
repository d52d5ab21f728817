#!/usr/bin/env python3
"""Whether a victim training has converged, from its log.csv.

    python3 scripts/converged.py LOG.csv [--window 100] [--min-std 0.2]

The criterion (docs/training.md, "Paper-scale victims"), checked at every
iteration t >= 2 * window, on the two windows A = (t - 2w, t - w] and
B = (t - w, t]:
  1. reward: mean reward_per_step over B exceeds that over A by less than
     0.5% of |mean over A|;
  2. action std: its mean over B differs from that over A by less than 1%,
     or the std is within 0.005 of its floor min_std;
  3. falls: fewer than 1 fall per iteration on average over B.
Prints the first iteration at which all three hold (and each measure
there), or "not converged" with the measures at the last iteration.
Exit code 0 when converged, 1 when not, 2 on bad input.
"""

import csv
import sys


def mean(xs):
    return sum(xs) / len(xs)


def measures(rows, t, w):
    a, b = rows[t - 2 * w:t - w], rows[t - w:t]
    ra, rb = mean([r["reward_per_step"] for r in a]), mean([r["reward_per_step"] for r in b])
    sa, sb = mean([r["std"] for r in a]), mean([r["std"] for r in b])
    fb = mean([r["falls"] for r in b])
    return ra, rb, sa, sb, fb


def main(argv):
    args = argv[1:]
    if not args:
        print(__doc__, file=sys.stderr)
        return 2
    w, floor = 100, 0.2
    path = args.pop(0)
    while args:
        flag = args.pop(0)
        if flag == "--window" and args:
            w = int(args.pop(0))
        elif flag == "--min-std" and args:
            floor = float(args.pop(0))
        else:
            print(f"converged.py: unknown argument {flag!r}", file=sys.stderr)
            return 2
    try:
        with open(path, newline="") as f:
            rows = [{k: float(v) for k, v in r.items() if k in ("reward_per_step", "std", "falls")} for r in csv.DictReader(f)]
    except (OSError, ValueError, KeyError) as e:
        print(f"converged.py: {path}: {e}", file=sys.stderr)
        return 2
    if len(rows) < 2 * w:
        print(f"not converged: {len(rows)} iterations, the criterion needs {2 * w}")
        return 1
    for t in range(2 * w, len(rows) + 1):
        ra, rb, sa, sb, fb = measures(rows, t, w)
        reward = rb - ra < 0.005 * abs(ra)
        std = abs(sb - sa) < 0.01 * sa or sb - floor < 0.005
        if reward and std and fb < 1.0:
            print(f"converged at iteration {t}: reward {ra:.4f} -> {rb:.4f}, std {sa:.4f} -> {sb:.4f}, falls/iteration {fb:.2f}")
            return 0
    print(f"not converged after {len(rows)} iterations: reward {ra:.4f} -> {rb:.4f}, std {sa:.4f} -> {sb:.4f}, falls/iteration {fb:.2f}")
    return 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))

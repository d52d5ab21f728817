#!/usr/bin/env python3
"""The bootstrap intervals of src/eval/stats.rs, recomputed from their definition.

Pure Python (hashlib for the seed tree, ChaCha8 written out below); numpy,
when installed, only cross-checks the percentile rule.

    python3 scripts/bootstrap.py                      # the values pinned by src/eval/stats.rs's tests
    python3 scripts/bootstrap.py SEED mean|sum X...   # the 95% interval of X's episodes, run seed SEED

A run with master seed SEED bootstraps with the key root(SEED)/eval.
"""

import hashlib
import struct
import sys

MASK = 0xFFFFFFFF
RESAMPLES = 2000


def root(seed):
    return hashlib.sha256(b"agmr-repro/seed/v1" + struct.pack("<Q", seed)).digest()


def child(key, label):
    return hashlib.sha256(key + b"\x00" + label.encode()).digest()


def rotl(x, n):
    return ((x << n) | (x >> (32 - n))) & MASK


def chacha8_block(key_words, counter):
    """One ChaCha block, 8 rounds: rand_chacha's layout (64-bit block counter
    in words 12-13, stream 0 in words 14-15)."""
    s = [0x61707865, 0x3320646E, 0x79622D32, 0x6B206574] + key_words + [counter & MASK, counter >> 32, 0, 0]
    x = list(s)

    def qr(a, b, c, d):
        x[a] = (x[a] + x[b]) & MASK
        x[d] = rotl(x[d] ^ x[a], 16)
        x[c] = (x[c] + x[d]) & MASK
        x[b] = rotl(x[b] ^ x[c], 12)
        x[a] = (x[a] + x[b]) & MASK
        x[d] = rotl(x[d] ^ x[a], 8)
        x[c] = (x[c] + x[d]) & MASK
        x[b] = rotl(x[b] ^ x[c], 7)

    for _ in range(4):
        qr(0, 4, 8, 12)
        qr(1, 5, 9, 13)
        qr(2, 6, 10, 14)
        qr(3, 7, 11, 15)
        qr(0, 5, 10, 15)
        qr(1, 6, 11, 12)
        qr(2, 7, 8, 13)
        qr(3, 4, 9, 14)
    return [(a + b) & MASK for a, b in zip(x, s)]


class ChaCha8:
    """ChaCha8Rng::from_seed(seed), read with next_u64 (low word first)."""

    def __init__(self, seed):
        self.key = list(struct.unpack("<8I", seed))
        self.counter = 0
        self.words = []

    def next_u32(self):
        if not self.words:
            self.words = chacha8_block(self.key, self.counter)
            self.counter += 1
        return self.words.pop(0)

    def next_u64(self):
        lo = self.next_u32()
        return lo | (self.next_u32() << 32)


def index_below(rng, n):
    """Lemire's multiply-shift with rejection."""
    reject = (2**64 - n) % n
    while True:
        m = rng.next_u64() * n
        if m & (2**64 - 1) >= reject:
            return m >> 64


def percentile(y, num, den):
    """Type 7 at p = num/den, h split exactly into j and h - j."""
    h = (len(y) - 1) * num
    j, rem = divmod(h, den)
    if rem == 0:
        return y[j]
    return y[j] + (rem / den) * (y[j + 1] - y[j])


def interval(eval_key, xs, mean, resamples=RESAMPLES):
    rng = ChaCha8(child(eval_key, "bootstrap"))
    n = len(xs)
    stats = []
    for _ in range(resamples):
        s = 0.0
        for _ in range(n):
            s += xs[index_below(rng, n)]
        stats.append(s / n if mean else s)
    stats.sort()
    lo, hi = percentile(stats, 1, 40), percentile(stats, 39, 40)
    try:
        import numpy as np

        want = np.percentile(np.array(stats), [2.5, 97.5])
        assert abs(want[0] - lo) <= 1e-12 * max(1.0, abs(lo)) and abs(want[1] - hi) <= 1e-12 * max(1.0, abs(hi)), (want, lo, hi)
    except ImportError:
        pass
    return lo, hi


# The fixed data of src/eval/stats.rs's test `matches_the_independent_python_values`.
R = [0.31, 0.27, 0.35, 0.12, 0.44, 0.29, 0.38, 0.05, 0.41, 0.33]
R2 = [0.22, 0.30, 0.18, 0.10, 0.35, 0.31, 0.20, 0.02, 0.30, 0.29]
FELL = [0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0]


def bits(x):
    return "0x%016x" % struct.unpack("<Q", struct.pack("<d", x))[0]


def main(args):
    if args:
        seed, kind, xs = int(args[0]), args[1], [float(a) for a in args[2:]]
        lo, hi = interval(child(root(seed), "eval"), xs, kind == "mean")
        print(f"[{lo!r}, {hi!r}]")
        return
    key = child(root(0), "eval")
    rng = ChaCha8(child(key, "bootstrap"))
    print("first words:", [hex(rng.next_u64()) for _ in range(2)])
    d = [a - b for a, b in zip(R, R2)]
    for name, xs, mean in [("mean R", R, True), ("sum FELL", FELL, False), ("paired R - R2", d, True)]:
        lo, hi = interval(key, xs, mean)
        print(f"{name}: [{lo!r}, {hi!r}] = ({bits(lo)}, {bits(hi)})")


if __name__ == "__main__":
    main(sys.argv[1:])

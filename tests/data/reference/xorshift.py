#!/usr/bin/env python3
"""The xorshift64* sequence of spherefit::rng::XorShift64, computed with Python's exact
integers, for the pinned values in src/rng.rs (`pinned_sequence`): the same seed must give
these bits on every target (the synthetic scenes and the fit's k-means depend on it).

Run: python3 tests/data/reference/xorshift.py   (prints Rust array literals)
Reference: Vigna, "An experimental exploration of Marsaglia's xorshift generators,
scrambled" (2016): x ^= x >> 12; x ^= x << 25; x ^= x >> 27; return x * 0x2545F4914F6CDD1D.
"""
import math

MASK = (1 << 64) - 1


class XorShift64:
    def __init__(self, seed):
        self.state = seed if seed != 0 else 0x9E3779B97F4A7C15

    def next_u64(self):
        x = self.state
        x ^= x >> 12
        x ^= (x << 25) & MASK
        x ^= x >> 27
        self.state = x
        return (x * 0x2545F4914F6CDD1D) & MASK

    def next_f64(self):
        return (self.next_u64() >> 11) * (1.0 / (1 << 53))

    def normal(self):
        u1 = max(self.next_f64(), 1e-300)
        u2 = self.next_f64()
        return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


def main():
    for seed in (7, 0, 0xDEADBEEF):
        g = XorShift64(seed)
        print(f"seed {seed:#x}: next_u64 x 6")
        print("[" + ", ".join(f"0x{g.next_u64():016X}" for _ in range(6)) + "]")
    g = XorShift64(7)
    print("seed 7: next_f64 x 4 (exact: 53-bit integers / 2^53)")
    print("[" + ", ".join(repr(g.next_f64()) for _ in range(4)) + "]")
    g = XorShift64(7)
    print("seed 7: below(1000) x 6")
    print("[" + ", ".join(str(g.next_u64() % 1000) for _ in range(6)) + "]")
    g = XorShift64(7)
    print("seed 7: normal x 4 (libm vs CPython's libm: to a few ulps)")
    print("[" + ", ".join(repr(g.normal()) for _ in range(4)) + "]")


if __name__ == "__main__":
    main()

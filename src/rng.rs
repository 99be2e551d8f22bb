//! A tiny deterministic generator (xorshift64*), so the core and the synthetic scenes
//! need no `rand`: same seed, same bits, on every target.

/// xorshift64* generator. Not for cryptography.
#[derive(Debug, Clone)]
pub struct XorShift64 {
    state: u64,
}

impl XorShift64 {
    /// A generator from a seed; seed 0 is remapped (xorshift must not start at 0).
    pub fn new(seed: u64) -> Self {
        XorShift64 {
            state: if seed == 0 {
                0x9E37_79B9_7F4A_7C15
            } else {
                seed
            },
        }
    }
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.state;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.state = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    /// Uniform integer in `0..n` (`n > 0`).
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n.max(1)
    }
    /// Standard normal deviate (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.next_f64().max(1e-300);
        let u2 = self.next_f64();
        libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(2.0 * core::f64::consts::PI * u2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sequences of `tests/data/reference/xorshift.py` (Python's exact integers, from
    /// Vigna's definition): the same bits on every target.
    static PINNED_U64: [(u64, [u64; 6]); 3] = [
        (
            7,
            [
                0xD1FB_AF7F_728D_2EAE,
                0xEDA4_6C77_629D_A6AE,
                0x16DF_9D6A_C76B_D322,
                0x1B8D_7895_3576_722E,
                0x5FE1_948D_3F2B_2C11,
                0x6843_1CEE_BB4F_5274,
            ],
        ),
        (
            0,
            [
                0x0D83_B3E2_9A21_487A,
                0x54C4_4C79_F1FE_9D67,
                0xA845_F342_007A_0E78,
                0x7D6E_0B87_8A79_4779,
                0x90D8_D6E5_A10D_D485,
                0x9DE6_CF0F_6D5A_586E,
            ],
        ),
        (
            0xDEAD_BEEF,
            [
                0x4615_1251_B681_BADA,
                0x7DB2_11D8_263E_F2A6,
                0x4BFD_EEA9_8D3B_4D52,
                0xB96C_3191_798B_F3F9,
                0x223F_37A4_71E5_E3AB,
                0xF094_01E7_0D79_AD3B,
            ],
        ),
    ];
    static PINNED_F64: [f64; 4] = [
        0.8202466665411988,
        0.9282901565044228,
        0.08934959275158794,
        0.10762742655557545,
    ];
    static PINNED_BELOW_1000: [u64; 6] = [822, 438, 474, 918, 41, 316];
    /// Box–Muller through libm here and CPython's math there: equal to a few ulps.
    static PINNED_NORMAL: [f64; 4] = [
        0.5666978346953067,
        1.7141420245067802,
        -1.1702706619638308,
        0.2695860571589405,
    ];
    const TOL_NORMAL_REL: f64 = 1e-14;

    #[test]
    fn pinned_sequence() {
        for (seed, want) in PINNED_U64 {
            let mut g = XorShift64::new(seed);
            for (i, w) in want.iter().enumerate() {
                assert_eq!(g.next_u64(), *w, "seed {seed:#x}, draw {i}");
            }
        }
        let mut g = XorShift64::new(7);
        for w in PINNED_F64 {
            assert_eq!(g.next_f64().to_bits(), w.to_bits());
        }
        let mut g = XorShift64::new(7);
        for w in PINNED_BELOW_1000 {
            assert_eq!(g.below(1000), w);
        }
        let mut g = XorShift64::new(7);
        for w in PINNED_NORMAL {
            let x = g.normal();
            assert!((x - w).abs() <= TOL_NORMAL_REL * w.abs(), "{x} vs {w}");
        }
    }
    #[test]
    fn deterministic_and_in_range() {
        let mut a = XorShift64::new(7);
        let mut b = XorShift64::new(7);
        for _ in 0..1000 {
            let x = a.next_f64();
            assert_eq!(x.to_bits(), b.next_f64().to_bits());
            assert!((0.0..1.0).contains(&x));
        }
    }
}

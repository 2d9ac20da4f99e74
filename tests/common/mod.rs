//! Independent references for the integration tests: written by hand from the corrected
//! equations (ERRATA.md), never generated, so that they can disagree with the generator.
#![allow(dead_code)]

/// Table 3.1 parameters (g = 9.81), as the simplified model needs them.
#[derive(Clone, Copy, Debug)]
pub struct Simplified {
    pub m1: f64,
    pub m2: f64,
    pub l1: f64,
    pub l2: f64,
    pub big_l1: f64,
    pub j1: f64,
    pub j2: f64,
    pub b1: f64,
    pub b2: f64,
    pub g: f64,
}

impl Default for Simplified {
    fn default() -> Self {
        Simplified {
            m1: 0.05,
            m2: 0.02195,
            l1: 0.125,
            l2: 0.125,
            big_l1: 0.25,
            j1: 0.0002671,
            j2: 0.00011462,
            b1: 0.0,
            b2: 0.00025,
            g: 9.81,
        }
    }
}

impl Simplified {
    /// Forward dynamics: the corrected eq. 18 solved by hand for the accelerations
    /// (Cramer's rule on the 2x2 mass matrix).
    pub fn xdot(&self, x: [f64; 4], tau1: f64, tau2: f64) -> [f64; 4] {
        let [_, th0d, th1, th1d] = x;
        let (s, c) = th1.sin_cos();
        let s2 = (2.0 * th1).sin();
        let j0h = self.j1 + self.m1 * self.l1 * self.l1 + self.m2 * self.big_l1 * self.big_l1;
        let j2h = self.j2 + self.m2 * self.l2 * self.l2;
        let k = self.m2 * self.big_l1 * self.l2;
        let m00 = j0h + j2h * s * s;
        let m01 = k * c;
        let m11 = j2h;
        let r0 = tau1 + k * s * th1d * th1d - th0d * th1d * j2h * s2 - self.b1 * th0d;
        let r1 =
            tau2 + 0.5 * th0d * th0d * j2h * s2 - self.b2 * th1d - self.g * self.m2 * self.l2 * s;
        let det = m00 * m11 - m01 * m01;
        // The ERRATA's common denominator, written out separately as a cross-check.
        let det_errata = j0h * j2h + j2h * j2h * s * s - k * k * c * c;
        debug_assert!((det - det_errata).abs() <= 1e-14 * det.abs());
        [
            th0d,
            (m11 * r0 - m01 * r1) / det,
            th1d,
            (m00 * r1 - m01 * r0) / det,
        ]
    }

    /// Total energy (eq. 9-13 with the simplified inertias): zero hanging at rest.
    pub fn energy(&self, x: [f64; 4]) -> f64 {
        let [_, th0d, th1, th1d] = x;
        let (s, c) = th1.sin_cos();
        let j0h = self.j1 + self.m1 * self.l1 * self.l1 + self.m2 * self.big_l1 * self.big_l1;
        let j2h = self.j2 + self.m2 * self.l2 * self.l2;
        let k = self.m2 * self.big_l1 * self.l2;
        0.5 * th0d * th0d * (j0h + j2h * s * s)
            + 0.5 * j2h * th1d * th1d
            + k * c * th0d * th1d
            + self.g * self.m2 * self.l2 * (1.0 - c)
    }
}

/// A small deterministic generator (SplitMix64) for test points, so tests need no extra crate.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        let unit = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * unit
    }
    /// A random Furuta state: angles in [-pi, pi] (and beyond), rates up to `rate`.
    pub fn state(&mut self, rate: f64) -> [f64; 4] {
        [
            self.uniform(-4.0, 4.0),
            self.uniform(-rate, rate),
            self.uniform(-4.0, 4.0),
            self.uniform(-rate, rate),
        ]
    }
}

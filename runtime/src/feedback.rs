//! The stabilising gains of pre-stabilised predictions ([`crate::PredictionFeedback`]).
//!
//! [`Gains::update`] writes `K(i)` for stages `0..Hp` from the linearisation (`A(i)`, `B(i)`)
//! and the planned inputs, without allocation: the reference LQR gain at every stage
//! ([`FeedbackGain::Lqr`]) or the backward Riccati recursion along the linearisation
//! ([`FeedbackGain::Tvlqr`]). Inputs on a bound get a zero gain (clamped), and so do stages
//! outside the feedback region ([`crate::PredictionFeedback::region`]), unless an energy pump
//! ([`crate::EnergyPump`]) is the policy there: its gain is then the pump's gradient.

use crate::outputs::OutputData;
use crate::problem::{Bounds, EnergyPump, FeedbackGain};
use alloc::vec;
use alloc::vec::Vec;

/// The linearisation `A(i)`, `B(i)` of stages `0..Hp`.
type Linearisation<'a, const NX: usize, const NU: usize> =
    (&'a [[[f64; NX]; NX]], &'a [[[f64; NU]; NX]]);

/// The gains and what they are computed from (all allocated once).
#[derive(Clone, Debug)]
pub(crate) struct Gains<const NX: usize, const NU: usize> {
    kind: FeedbackGain,
    /// The reference LQR feedback `du = k_ref dx` (the sign folded in: `-K` of
    /// [`crate::lqr::state_feedback`]).
    k_ref: [[f64; NX]; NU],
    /// The reference LQR cost-to-go (the Riccati recursion's `P(Hp)`).
    p_ref: [[f64; NX]; NX],
    q: [[f64; NX]; NX],
    r: [[f64; NU]; NU],
    bounds: Option<Bounds<NU>>,
    /// The largest cost-to-go `(x - r)' P (x - r)` fed back.
    region: f64,
    /// The policy outside the region (zero without).
    pump: Option<EnergyPump>,
    /// `K(i)[m][l]`, flat `(i NU + m) NX + l`.
    pub k: Vec<f64>,
}

/// Whether input `m` of `u` sits on (or beyond) a bound.
fn clamped<const NU: usize>(bounds: &Option<Bounds<NU>>, u: &[f64; NU], m: usize) -> bool {
    bounds.as_ref().is_some_and(|b| {
        let tol = |v: f64| 1e-7 * (1.0 + v.abs());
        (b.upper[m].is_finite() && u[m] >= b.upper[m] - tol(b.upper[m]))
            || (b.lower[m].is_finite() && u[m] <= b.lower[m] + tol(b.lower[m]))
    })
}

/// Solves `S X = RHS` in place (`S` symmetric positive definite, `NU x NU`; `RHS` `NU x NX`)
/// by Cholesky. Returns false if `S` is not positive definite.
fn spd_solve<const NX: usize, const NU: usize>(
    s: &mut [[f64; NU]; NU],
    rhs: &mut [[f64; NX]; NU],
) -> bool {
    for j in 0..NU {
        let mut d = s[j][j];
        for k in 0..j {
            d -= s[j][k] * s[j][k];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = crate::math::sqrt(d);
        s[j][j] = d;
        for i in j + 1..NU {
            let mut t = s[i][j];
            for k in 0..j {
                t -= s[i][k] * s[j][k];
            }
            s[i][j] = t / d;
        }
    }
    for c in 0..NX {
        for i in 0..NU {
            let mut t = rhs[i][c];
            for k in 0..i {
                t -= s[i][k] * rhs[k][c];
            }
            rhs[i][c] = t / s[i][i];
        }
        for i in (0..NU).rev() {
            let mut t = rhs[i][c];
            for k in i + 1..NU {
                t -= s[k][i] * rhs[k][c];
            }
            rhs[i][c] = t / s[i][i];
        }
    }
    true
}

impl<const NX: usize, const NU: usize> Gains<NX, NU> {
    /// From the reference LQR `(P, K)` of [`crate::lqr::state_feedback`] (row-major, `u = -K x`).
    pub fn new(
        kind: FeedbackGain,
        lqr: (&[f64], &[f64]),
        q: [[f64; NX]; NX],
        r: [[f64; NU]; NU],
        bounds: Option<Bounds<NU>>,
        (region, hp): (f64, usize),
        pump: Option<EnergyPump>,
    ) -> Self {
        let (p, k) = lqr;
        Gains {
            kind,
            k_ref: core::array::from_fn(|m| core::array::from_fn(|l| -k[m * NX + l])),
            p_ref: core::array::from_fn(|i| core::array::from_fn(|j| p[i * NX + j])),
            q,
            r,
            bounds,
            region,
            pump,
            k: vec![0.0; hp * NU * NX],
        }
    }

    /// With the reference LQR gain ([`FeedbackGain::Lqr`]), the feedback part of the input at
    /// state `x` with reference `r`: `-K (x - r)` inside the region, outside it the energy
    /// pump's input at `pumped` (its energy and phase at `x`) or 0. The iterate's inputs are
    /// kept on `u(i) = w(c(i)) + policy(x(i), r(i))`, so that the OCP has only the offsets `w`
    /// as its free inputs. `None` for the time-varying gain (its nominal is the iterate itself).
    pub fn policy(
        &self,
        x: &[f64; NX],
        r: &[f64; NX],
        pumped: Option<(f64, f64)>,
    ) -> Option<[f64; NU]> {
        if self.kind != FeedbackGain::Lqr {
            return None;
        }
        if self.inside(x, r) {
            return Some(core::array::from_fn(|m| {
                (0..NX).map(|l| self.k_ref[m][l] * (x[l] - r[l])).sum()
            }));
        }
        let mut u = [0.0; NU];
        if let (Some(p), Some((e, s))) = (&self.pump, pumped) {
            u[p.input] = p.input(e, s);
        }
        Some(u)
    }

    /// Whether the planned state `x` is inside the feedback region around `r`.
    pub fn inside(&self, x: &[f64; NX], r: &[f64; NX]) -> bool {
        if self.region == f64::INFINITY {
            return true;
        }
        let mut v = 0.0;
        for i in 0..NX {
            for j in 0..NX {
                v += (x[i] - r[i]) * self.p_ref[i][j] * (x[j] - r[j]);
            }
        }
        v <= self.region
    }

    /// `K(i)` for stages `0..Hp` at the linearisation `a`, `b` with the planned states `x` and
    /// inputs `u` (one per stage) and the reference `r`. A non-finite or indefinite Riccati
    /// step leaves that stage's gain zero.
    /// `outputs`: the model's outputs and their Jacobians along the iterate, for the energy
    /// pump's gain (the gradient of its policy).
    pub fn update(
        &mut self,
        (a, b): Linearisation<'_, NX, NU>,
        x: &[[f64; NX]],
        u: &[[f64; NU]],
        r: &[[f64; NX]],
        outputs: Option<&OutputData<'_, NX, NU>>,
    ) {
        let hp = a.len();
        match self.kind {
            FeedbackGain::Lqr => {
                // No clamping: the gain is part of the policy the iterate follows
                // ([`Self::policy`]).
                for i in 0..hp {
                    let inside = self.inside(&x[i], &r[i]);
                    let k = &mut self.k[i * NU * NX..(i + 1) * NU * NX];
                    if inside {
                        for m in 0..NU {
                            k[m * NX..(m + 1) * NX].copy_from_slice(&self.k_ref[m]);
                        }
                        continue;
                    }
                    k.fill(0.0);
                    if let (Some(p), Some(out)) = (&self.pump, outputs) {
                        let (e, de, _) = out.at(i, 0, p.energy);
                        let (s, ds, _) = out.at(i, 0, p.phase);
                        let (_, grad) = p.policy((e, de), (s, ds));
                        k[p.input * NX..(p.input + 1) * NX].copy_from_slice(&grad);
                    }
                }
            }
            FeedbackGain::Tvlqr => {
                let mut p = self.p_ref;
                for i in (0..hp).rev() {
                    let (ai, bi) = (&a[i], &b[i]);
                    let inside = self.inside(&x[i], &r[i]);
                    // PB = P B, PA = P A.
                    let mut pb = [[0.0; NU]; NX];
                    let mut pa = [[0.0; NX]; NX];
                    for r in 0..NX {
                        for c in 0..NX {
                            let pv = p[r][c];
                            for m in 0..NU {
                                pb[r][m] += pv * bi[c][m];
                            }
                            for l in 0..NX {
                                pa[r][l] += pv * ai[c][l];
                            }
                        }
                    }
                    // S = R + B' P B; RHS = -B' P A; clamped inputs: identity rows, zero RHS.
                    let mut s = self.r;
                    let mut rhs = [[0.0; NX]; NU];
                    for m in 0..NU {
                        for n in 0..NU {
                            for r in 0..NX {
                                s[m][n] += bi[r][m] * pb[r][n];
                            }
                        }
                        for l in 0..NX {
                            for r in 0..NX {
                                rhs[m][l] -= bi[r][m] * pa[r][l];
                            }
                        }
                    }
                    for m in 0..NU {
                        if !inside || clamped(&self.bounds, &u[i], m) {
                            for n in 0..NU {
                                s[m][n] = 0.0;
                                s[n][m] = 0.0;
                            }
                            s[m][m] = 1.0;
                            rhs[m] = [0.0; NX];
                        }
                    }
                    let ok =
                        spd_solve(&mut s, &mut rhs) && rhs.iter().flatten().all(|v| v.is_finite());
                    if !ok {
                        rhs = [[0.0; NX]; NU];
                    }
                    for m in 0..NU {
                        self.k[(i * NU + m) * NX..(i * NU + m + 1) * NX].copy_from_slice(&rhs[m]);
                    }
                    // P = Q + Acl' P Acl + K' R K, Acl = A + B K.
                    let mut acl = *ai;
                    for r in 0..NX {
                        for l in 0..NX {
                            for m in 0..NU {
                                acl[r][l] += bi[r][m] * rhs[m][l];
                            }
                        }
                    }
                    let mut pacl = [[0.0; NX]; NX];
                    for r in 0..NX {
                        for c in 0..NX {
                            for l in 0..NX {
                                pacl[r][l] += p[r][c] * acl[c][l];
                            }
                        }
                    }
                    let mut next = self.q;
                    for r in 0..NX {
                        for l in 0..NX {
                            let mut t = 0.0;
                            for c in 0..NX {
                                t += acl[c][r] * pacl[c][l];
                            }
                            for m in 0..NU {
                                for n in 0..NU {
                                    t += rhs[m][r] * self.r[m][n] * rhs[n][l];
                                }
                            }
                            next[r][l] += t;
                        }
                    }
                    for r in 0..NX {
                        for l in r + 1..NX {
                            let avg = 0.5 * (next[r][l] + next[l][r]);
                            next[r][l] = avg;
                            next[l][r] = avg;
                        }
                    }
                    if next.iter().flatten().all(|v| v.is_finite()) {
                        p = next;
                    }
                }
            }
        }
    }
}

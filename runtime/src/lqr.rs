//! Discrete LQR by Riccati iteration, and the NMPC's terminal cost-to-go.
//!
//! The OCP penalises input *moves* `du`, so its infinite-horizon tail is an LQ problem in the
//! augmented state `z(i) = [x(i); u(i-1)]` with input `du(i)`:
//! `z(i+1) = [[A, B], [0, I]] z(i) + [[B], [I]] du(i)`, stage cost
//! `||x(i)||_Q^2 + ||du(i)||_R^2`. Its cost-to-go `V(z) = z' P z` (which includes the stage
//! cost of `x` at the current time) is the terminal cost: the finite-horizon problem with
//! `V(z(Hp))` in place of the stage cost at `Hp` equals the infinite-horizon one near the
//! reference.

use crate::discretisation::rk4_with_sensitivities;
use crate::error::LqrError;
use crate::problem::OcpDefinition;
use alloc::vec;
use alloc::vec::Vec;
use generated::Model;
use nalgebra::DMatrix;

/// Solves `P = Q + A'PA - A'PB (R + B'PB)^{-1} B'PA` by fixed-point iteration from `P = Q`,
/// until the largest change is below `tol * (1 + max|P|)`. Returns `P` and the gain `K` with
/// `u = -K x`.
///
/// The fixed-point iteration converges linearly, by the square of the closed loop's slowest
/// pole per iteration: a weight that leaves a mode nearly uncosted (`1e-7` on the Furuta
/// arm's angle against `0.9` on its rate) puts that pole within `1e-5` of the unit circle, and
/// `max_iterations` is not enough. Then the same stabilising solution is computed by the
/// structure-preserving doubling algorithm (`riccati_doubling`), which converges
/// quadratically; only when that fails too is the iteration reported as not converged.
pub fn discrete_riccati(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    tol: f64,
    max_iterations: usize,
) -> Result<(DMatrix<f64>, DMatrix<f64>), LqrError> {
    let mut p = q.clone();
    for _ in 0..max_iterations {
        let (next, k) = riccati_step(a, b, q, r, &p)?;
        let change = (&next - &p).amax();
        let scale = 1.0 + next.amax();
        p = next;
        if !change.is_finite() {
            return Err(LqrError::NonFinite);
        }
        if change <= tol * scale {
            return Ok((p, k));
        }
    }
    riccati_doubling(a, b, q, r, tol).ok_or(LqrError::NotConverged(max_iterations))
}

/// The most doubling steps of [`riccati_doubling`]: step `k` is the fixed-point iterate
/// `2^k`, so 64 stand for more iterations than can ever be run.
const MAX_DOUBLINGS: usize = 64;

/// The stabilising solution of the same Riccati equation by the structure-preserving doubling
/// algorithm (Chu, Fan and Lin, Linear Algebra Appl. 396, 2005), from `A0 = A`,
/// `G0 = B R^-1 B'`, `H0 = Q`, with `W = I + G H`:
/// `A+ = A W^-1 A`, `G+ = G + A W^-1 G A'`, `H+ = H + A' H W^-1 A`; `H` converges to `P`
/// quadratically. The result is polished by one fixed-point step (which also gives `K`) and
/// accepted only if that step changes it by less than `sqrt(tol)` relative: `None` for a pair
/// that is not stabilisable (or not detectable) where the iteration does not settle.
fn riccati_doubling(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    tol: f64,
) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
    let n = a.nrows();
    let r_inv_bt = r.clone().cholesky()?.solve(&b.transpose());
    let mut g = b * r_inv_bt;
    let mut h = q.clone();
    let mut ak = a.clone();
    let identity = DMatrix::<f64>::identity(n, n);
    let mut converged = false;
    for _ in 0..MAX_DOUBLINGS {
        let w = (&identity + &g * &h).lu();
        // W^-1 A and W^-1 G (W is invertible: the eigenvalues of I + G H are >= 1 for
        // positive semidefinite G and H).
        let w_inv_a = w.solve(&ak)?;
        let w_inv_g = w.solve(&g)?;
        let next_h = &h + ak.transpose() * &h * &w_inv_a;
        let next_g = &g + &ak * &w_inv_g * ak.transpose();
        let next_a = &ak * &w_inv_a;
        let change = (&next_h - &h).amax();
        // Symmetrise against round-off drift, as the fixed-point step does.
        h = (&next_h + next_h.transpose()) * 0.5;
        g = (&next_g + next_g.transpose()) * 0.5;
        ak = next_a;
        if !change.is_finite() || !h.amax().is_finite() {
            return None;
        }
        if change <= tol * h.amax() {
            converged = true;
            break;
        }
    }
    if !converged {
        return None;
    }
    let (p, k) = riccati_step(a, b, q, r, &h).ok()?;
    let residual = (&p - &h).amax();
    (residual.is_finite() && residual <= crate::math::sqrt(tol) * p.amax().max(f64::MIN_POSITIVE))
        .then_some((p, k))
}

fn riccati_step(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, DMatrix<f64>), LqrError> {
    let pb = p * b;
    let s = r + b.transpose() * &pb;
    let chol = s.cholesky().ok_or(LqrError::Singular)?;
    let k = chol.solve(&(pb.transpose() * a));
    let next = q + a.transpose() * p * a - a.transpose() * &pb * &k;
    // Symmetrise against round-off drift.
    let next = (&next + next.transpose()) * 0.5;
    Ok((next, k))
}

/// The RK4 discretisation (the OCP's `Ts` and substeps) linearised at the OCP's reference.
fn reference_linearisation<M, const NX: usize, const NU: usize, const ND: usize>(
    model: &M,
    ocp: &OcpDefinition<NX, NU>,
    disturbance: &[f64; ND],
) -> crate::discretisation::Discretised<NX, NU, ND>
where
    M: Model<NX, NU, ND> + ?Sized,
{
    rk4_with_sensitivities(
        model,
        &ocp.reference,
        &ocp.input_reference,
        disturbance,
        ocp.ts,
        ocp.substeps,
    )
}

/// The LQR cost-to-go `P` ((NX+NU) x (NX+NU), row-major) on `z = [x - r; u - u_ref]` at the
/// OCP's reference, for the OCP's `Q`, `R`, `Ts` and RK4 substeps: see the module docs.
pub fn terminal_cost_to_go<M, const NX: usize, const NU: usize, const ND: usize>(
    model: &M,
    ocp: &OcpDefinition<NX, NU>,
    disturbance: &[f64; ND],
) -> Result<Vec<f64>, LqrError>
where
    M: Model<NX, NU, ND> + ?Sized,
{
    let lin = reference_linearisation(model, ocp, disturbance);
    let n = NX + NU;
    let mut az = DMatrix::<f64>::zeros(n, n);
    let mut bz = DMatrix::<f64>::zeros(n, NU);
    let mut qz = DMatrix::<f64>::zeros(n, n);
    let mut r = DMatrix::<f64>::zeros(NU, NU);
    for i in 0..NX {
        for j in 0..NX {
            az[(i, j)] = lin.a[i][j];
            qz[(i, j)] = ocp.state_weight[i][j];
        }
        for j in 0..NU {
            az[(i, NX + j)] = lin.b[i][j];
            bz[(i, j)] = lin.b[i][j];
        }
    }
    for j in 0..NU {
        az[(NX + j, NX + j)] = 1.0;
        bz[(NX + j, j)] = 1.0;
        for l in 0..NU {
            r[(j, l)] = ocp.input_rate_weight[j][l];
        }
    }
    let (p, _) = discrete_riccati(&az, &bz, &qz, &r, 1e-12, 200_000)?;
    let mut out = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            out[i * n + j] = p[(i, j)];
        }
    }
    Ok(out)
}

/// The discrete LQR state feedback `u = u_ref - K (x - r)` (`K` is NU x NX, row-major) at the
/// OCP's reference, for the stage weight `Q` and the OCP's `R` taken as a weight on `u`
/// itself (not on `du`): the plain 4-state regulator. The controller rolls out its saturated
/// policy as one candidate first plan ([`crate::controller::InitialGuess::SaturatedLqr`]).
pub fn state_feedback_gain<M, const NX: usize, const NU: usize, const ND: usize>(
    model: &M,
    ocp: &OcpDefinition<NX, NU>,
    disturbance: &[f64; ND],
) -> Result<Vec<f64>, LqrError>
where
    M: Model<NX, NU, ND> + ?Sized,
{
    Ok(state_feedback(model, ocp, disturbance)?.1)
}

/// The regulator of [`state_feedback_gain`] with its cost-to-go: `(P, K)`, `P` NX x NX and `K`
/// NU x NX, both row-major (`x' P x` includes the stage cost of `x`).
pub fn state_feedback<M, const NX: usize, const NU: usize, const ND: usize>(
    model: &M,
    ocp: &OcpDefinition<NX, NU>,
    disturbance: &[f64; ND],
) -> Result<(Vec<f64>, Vec<f64>), LqrError>
where
    M: Model<NX, NU, ND> + ?Sized,
{
    let lin = reference_linearisation(model, ocp, disturbance);
    let a = DMatrix::<f64>::from_fn(NX, NX, |i, j| lin.a[i][j]);
    let b = DMatrix::<f64>::from_fn(NX, NU, |i, j| lin.b[i][j]);
    let q = DMatrix::<f64>::from_fn(NX, NX, |i, j| ocp.state_weight[i][j]);
    let r = DMatrix::<f64>::from_fn(NU, NU, |i, j| ocp.input_rate_weight[i][j]);
    let (p, k) = discrete_riccati(&a, &b, &q, &r, 1e-12, 200_000)?;
    let mut pk = (vec![0.0; NX * NX], vec![0.0; NU * NX]);
    for i in 0..NX {
        for j in 0..NX {
            pk.0[i * NX + j] = p[(i, j)];
        }
    }
    for i in 0..NU {
        for j in 0..NX {
            pk.1[i * NX + j] = k[(i, j)];
        }
    }
    Ok(pk)
}

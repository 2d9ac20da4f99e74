//! Model functions: `dynamics`, the exact Jacobian (with xdot), forward- and central-difference
//! Jacobians built on `dynamics`, and forward-mode AD with dual numbers (`num-dual`) over a
//! hand-written closed form of the same dynamics. Before measuring, prints each method's
//! accuracy against the exact Jacobian and the op counts of the emitted code.
//!
//! `cargo bench --bench models -- --warm-up-time 1 --measurement-time 3`

use criterion::{criterion_group, criterion_main, Criterion};
use generated::{furuta_full, furuta_simplified};
use num_dual::{jacobian, DualNum, DualSVec64};
use std::hint::black_box;

type Jac = [[f64; 6]; 4];

/// Closed-form full-model dynamics, generic over the number type (for num-dual).
fn full_generic<T: DualNum<Primitive = f64> + Copy>(z: [T; 6], p: &furuta_full::Params) -> [T; 4] {
    let [_, th0d, th1, th1d, tau1, tau2] = z;
    let (s, c) = (th1.sin(), th1.cos());
    let j1xx_unused = p.m1 * p.d1 * p.d1 / 8.0;
    let _ = j1xx_unused;
    let j2xx = p.m2 * p.d2 * p.d2 / 8.0;
    let k = p.m2 * p.big_l1() * p.l2;
    let a = s * s * (p.m2 * p.l2 * p.l2 + p.J2yy)
        + c * c * j2xx
        + (p.J1zz + p.m1 * p.l1 * p.l1 + p.m2 * p.big_l1() * p.big_l1());
    let da = s * c * (2.0 * (p.m2 * p.l2 * p.l2 + p.J2yy - j2xx));
    let m01 = c * k;
    let m11 = p.J2zz + p.m2 * p.l2 * p.l2;
    let r0 = tau1 - da * th0d * th1d + s * th1d * th1d * k - th0d * p.b1;
    let r1 = tau2 + da * th0d * th0d * 0.5 - th1d * p.b2 - s * (p.g * p.m2 * p.l2);
    let det = a * m11 - m01 * m01;
    [
        th0d,
        (r0 * m11 - m01 * r1) / det,
        th1d,
        (a * r1 - m01 * r0) / det,
    ]
}

trait BigL1 {
    fn big_l1(&self) -> f64;
}
impl BigL1 for furuta_full::Params {
    fn big_l1(&self) -> f64 {
        self.L1
    }
}

/// Closed-form simplified dynamics (corrected eq. 18), generic over the number type.
fn simplified_generic<T: DualNum<Primitive = f64> + Copy>(
    z: [T; 6],
    p: &furuta_simplified::Params,
) -> [T; 4] {
    let [_, th0d, th1, th1d, tau1, tau2] = z;
    let (s, c) = (th1.sin(), th1.cos());
    let j0h = p.J1 + p.m1 * p.l1 * p.l1 + p.m2 * p.L1 * p.L1;
    let j2h = p.J2 + p.m2 * p.l2 * p.l2;
    let k = p.m2 * p.L1 * p.l2;
    let m00 = s * s * j2h + j0h;
    let m01 = c * k;
    let r0 = tau1 + s * th1d * th1d * k - s * c * th0d * th1d * (2.0 * j2h) - th0d * p.b1;
    let r1 = tau2 + s * c * th0d * th0d * j2h - th1d * p.b2 - s * (p.g * p.m2 * p.l2);
    let det = m00 * j2h - m01 * m01;
    [
        th0d,
        (r0 * j2h - m01 * r1) / det,
        th1d,
        (m00 * r1 - m01 * r0) / det,
    ]
}

fn dual_jacobian(
    f: impl Fn([DualSVec64<6>; 6]) -> [DualSVec64<6>; 4],
    z: [f64; 6],
) -> ([f64; 4], Jac) {
    let (v, j) = jacobian(
        |x: nalgebra::SVector<DualSVec64<6>, 6>| {
            nalgebra::SVector::<DualSVec64<6>, 4>::from(f(x.into()))
        },
        &nalgebra::SVector::<f64, 6>::from(z),
    );
    (
        v.into(),
        std::array::from_fn(|i| std::array::from_fn(|k| j[(i, k)])),
    )
}

fn fd_jacobian(f: impl Fn(&[f64; 6]) -> [f64; 4], z: [f64; 6], central: bool) -> Jac {
    let mut out = [[0.0; 6]; 4];
    let f0 = if central { [0.0; 4] } else { f(&z) };
    for k in 0..6 {
        let h = if central { 6e-6 } else { 1.5e-8 } * z[k].abs().max(1.0);
        let mut zp = z;
        zp[k] += h;
        let fp = f(&zp);
        let (fm, den) = if central {
            let mut zm = z;
            zm[k] -= h;
            (f(&zm), 2.0 * h)
        } else {
            (f0, h)
        };
        for i in 0..4 {
            out[i][k] = (fp[i] - fm[i]) / den;
        }
    }
    out
}

fn exact(j: &[[f64; 4]; 4], b: &[[f64; 1]; 4], bd: &[[f64; 1]; 4]) -> Jac {
    std::array::from_fn(|i| {
        std::array::from_fn(|k| {
            if k < 4 {
                j[i][k]
            } else if k == 4 {
                b[i][0]
            } else {
                bd[i][0]
            }
        })
    })
}

fn states() -> Vec<[f64; 6]> {
    let mut s: u64 = 7;
    let mut next = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    };
    (0..64)
        .map(|_| {
            [
                next() * 3.0,
                next() * 8.0,
                next() * 4.0,
                next() * 12.0,
                next() * 0.35,
                next() * 0.02,
            ]
        })
        .collect()
}

fn max_rel_err(a: &Jac, b: &Jac) -> f64 {
    let scale = b.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    a.iter()
        .flatten()
        .zip(b.iter().flatten())
        .fold(0.0f64, |m, (x, y)| {
            m.max((x - y).abs() / y.abs().max(1e-3 * scale))
        })
}

macro_rules! model_benches {
    ($c:expr, $name:literal, $m:ident, $generic:ident, $spec:literal) => {{
        let zs = states();
        let p = $m::Params::default();
        let f = |z: &[f64; 6]| $m::dynamics(&[z[0], z[1], z[2], z[3]], &[z[4]], &[z[5]]);
        let ex = |z: &[f64; 6]| {
            let j = $m::dynamics_jacobians(&[z[0], z[1], z[2], z[3]], &[z[4]], &[z[5]]);
            exact(&j.dfdx, &j.dfdu, &j.dfdd)
        };
        // Accuracy against the exact Jacobian, worst over the states.
        let (mut fwd, mut cen, mut ad) = (0.0f64, 0.0f64, 0.0f64);
        for &z in &zs {
            let e = ex(&z);
            fwd = fwd.max(max_rel_err(&fd_jacobian(f, z, false), &e));
            cen = cen.max(max_rel_err(&fd_jacobian(f, z, true), &e));
            ad = ad.max(max_rel_err(&dual_jacobian(|x| $generic(x, &p), z).1, &e));
        }
        let model = model_spec::compile_file(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/model-spec/specs/", $spec))).unwrap();
        let ops_dyn = model_spec::cse::op_count(&model.graph, &model.folded.xdot);
        let ops_jac = model_spec::cse::op_count(&model.graph, &model.folded.jacobian_outputs());
        eprintln!(
            "{}: worst relative error vs exact: forward-diff {:.1e}, central-diff {:.1e}, num-dual {:.1e}; ops dynamics {} tree / {} after CSE, dynamics+jacobians {} tree / {} after CSE",
            $name, fwd, cen, ad, ops_dyn.tree, ops_dyn.dag, ops_jac.tree, ops_jac.dag
        );
        let mut g = $c.benchmark_group($name);
        let mut i = 0usize;
        g.bench_function("dynamics", |b| b.iter(|| { i = (i + 1) & 63; f(black_box(&zs[i])) }));
        g.bench_function("exact_jacobian", |b| b.iter(|| { i = (i + 1) & 63; ex(black_box(&zs[i])) }));
        g.bench_function("forward_difference", |b| b.iter(|| { i = (i + 1) & 63; fd_jacobian(f, black_box(zs[i]), false) }));
        g.bench_function("central_difference", |b| b.iter(|| { i = (i + 1) & 63; fd_jacobian(f, black_box(zs[i]), true) }));
        g.bench_function("num_dual_forward_ad", |b| b.iter(|| { i = (i + 1) & 63; dual_jacobian(|x| $generic(x, &p), black_box(zs[i])) }));
        g.bench_function("params_dynamics", |b| b.iter(|| { i = (i + 1) & 63; let z = black_box(&zs[i]); black_box(&p).dynamics(&[z[0], z[1], z[2], z[3]], &[z[4]], &[z[5]]) }));
        g.bench_function("params_exact_jacobian", |b| b.iter(|| { i = (i + 1) & 63; let z = black_box(&zs[i]); black_box(&p).dynamics_jacobians(&[z[0], z[1], z[2], z[3]], &[z[4]], &[z[5]]) }));
        g.finish();
    }};
}

fn benches(c: &mut Criterion) {
    // The floor under every model function: one sine and one cosine of theta1 (LLVM fuses the
    // generated code's sin and cos into this one sincos call).
    let zs = states();
    let mut i = 0usize;
    c.bench_function("reference/sin_cos_theta1", |b| {
        b.iter(|| {
            i = (i + 1) & 63;
            black_box(zs[i][2]).sin_cos()
        })
    });
    model_benches!(
        c,
        "furuta_full",
        furuta_full,
        full_generic,
        "furuta_full.toml"
    );
    model_benches!(
        c,
        "furuta_simplified",
        furuta_simplified,
        simplified_generic,
        "furuta_simplified.toml"
    );
}

criterion_group! {
    name = models;
    // No HTML plots: criterion's plotting backend needs system fonts a fresh machine lacks.
    config = Criterion::default().without_plots();
    targets = benches
}
criterion_main!(models);

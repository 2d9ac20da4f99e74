//! The file `furuta codegen` writes, built with plain `rustc` into a program and run: its
//! `dynamics`, `dynamics_jacobians`, `mass_matrix`, `energy` and the `Params` methods (with
//! parameters other than the spec's, set through `Params::from_array`) must give what the
//! workspace's `generated` crate gives at random points, in the std form and in the no_std
//! form (libm's functions instead of std's), which nothing else evaluates.

mod support;
use support::{furuta_bin, libm_rlib, scratch};

use generated::furuta_full as reference;
use std::path::Path;
use std::process::Command;

/// A program that prints, for 40 pseudo-random points, the inputs and every output of the
/// generated file, as numbers in shortest round-trip form separated by spaces.
const MAIN: &str = r#"
use model::*;

fn main() {
    let mut s: u64 = 0x1234_5678;
    let mut r = move || {
        s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = s;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    for _ in 0..40 {
        let mut v: Vec<f64> = Vec::new();
        let mut x = [0.0; NX];
        for e in x.iter_mut() { *e = 4.0 * r(); }
        let mut u = [0.0; NU];
        for e in u.iter_mut() { *e = 0.3 * r(); }
        let mut d = [0.0; ND];
        for e in d.iter_mut() { *e = 0.01 * r(); }
        let mut q = [0.0; NQ];
        for i in 0..NQ { q[i] = x[2 * i]; }
        let mut p = Params::NOMINAL.to_array();
        for e in p.iter_mut() { *e *= 1.0 + 0.5 * r().abs(); }
        let params = Params::from_array(p);
        assert_eq!(params.to_array(), p);
        v.extend(x); v.extend(u); v.extend(d); v.extend(p);
        v.extend(dynamics(&x, &u, &d));
        let j = dynamics_jacobians(&x, &u, &d);
        v.extend(j.xdot); v.extend(j.dfdx.iter().flatten()); v.extend(j.dfdu.iter().flatten());
        v.extend(j.dfdd.iter().flatten());
        v.extend(mass_matrix(&q).iter().flatten());
        v.push(energy(&x));
        v.extend(params.dynamics(&x, &u, &d));
        let j = params.dynamics_jacobians(&x, &u, &d);
        v.extend(j.xdot); v.extend(j.dfdx.iter().flatten()); v.extend(j.dfdu.iter().flatten());
        v.extend(j.dfdd.iter().flatten());
        v.extend(params.mass_matrix(&q).iter().flatten());
        v.push(params.energy(&x));
        v.push(params.kinetic_energy(&x) + params.potential_energy(&x));
        let line: Vec<String> = v.iter().map(|e| format!("{e:?}")).collect();
        println!("{}", line.join(" "));
    }
}
"#;

/// What the reference crate gives for the inputs at the start of `row`, in the program's order.
fn expected(row: &[f64]) -> Vec<f64> {
    use reference::{Params, ND, NP, NQ, NU, NX};
    let mut k = 0;
    let mut take = |n: usize| {
        let s = row[k..k + n].to_vec();
        k += n;
        s
    };
    let x: [f64; NX] = take(NX).try_into().unwrap();
    let u: [f64; NU] = take(NU).try_into().unwrap();
    let d: [f64; ND] = take(ND).try_into().unwrap();
    let p: [f64; NP] = take(NP).try_into().unwrap();
    let mut q = [0.0; NQ];
    for i in 0..NQ {
        q[i] = x[2 * i];
    }
    let params = Params::from_array(p);
    let mut v: Vec<f64> = Vec::new();
    v.extend(x);
    v.extend(u);
    v.extend(d);
    v.extend(p);
    v.extend(reference::dynamics(&x, &u, &d));
    let j = reference::dynamics_jacobians(&x, &u, &d);
    v.extend(j.xdot);
    v.extend(j.dfdx.iter().flatten());
    v.extend(j.dfdu.iter().flatten());
    v.extend(j.dfdd.iter().flatten());
    v.extend(reference::mass_matrix(&q).iter().flatten());
    v.push(reference::energy(&x));
    v.extend(params.dynamics(&x, &u, &d));
    let j = params.dynamics_jacobians(&x, &u, &d);
    v.extend(j.xdot);
    v.extend(j.dfdx.iter().flatten());
    v.extend(j.dfdu.iter().flatten());
    v.extend(j.dfdd.iter().flatten());
    v.extend(params.mass_matrix(&q).iter().flatten());
    v.push(params.energy(&x));
    v.push(params.energy(&x));
    v
}

fn rustc() -> Command {
    Command::new(std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into()))
}

fn run_checked(cmd: &mut Command, what: &str) -> String {
    let o = cmd.output().unwrap();
    assert!(
        o.status.success(),
        "{what} failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout).unwrap()
}

#[test]
fn the_codegen_file_runs_and_agrees_with_the_generated_crate_std_and_no_std() {
    let spec = Path::new(env!("CARGO_MANIFEST_DIR")).join("model-spec/specs/furuta_full.toml");
    for no_std in [false, true] {
        let dir = scratch(if no_std {
            "codegen-run-nostd"
        } else {
            "codegen-run-std"
        });
        let lib = dir.join("model.rs");
        let mut cmd = Command::new(furuta_bin());
        cmd.arg("codegen").arg(&spec).arg("--out").arg(&lib);
        if no_std {
            cmd.arg("--no-std");
        }
        run_checked(&mut cmd, "furuta codegen");
        let mut build_lib = rustc();
        build_lib
            .args([
                "--crate-type",
                "rlib",
                "--crate-name",
                "model",
                "--edition",
                "2021",
            ])
            .args(["-C", "opt-level=1", "--out-dir"])
            .arg(&dir)
            .arg(&lib);
        let libm = libm_rlib();
        if no_std {
            build_lib
                .arg("--extern")
                .arg(format!("libm={}", libm.display()));
        }
        run_checked(&mut build_lib, "rustc (library)");
        let main = dir.join("main.rs");
        std::fs::write(&main, MAIN).unwrap();
        let exe = dir.join("check");
        let mut build_main = rustc();
        build_main
            .args(["--edition", "2021", "-C", "opt-level=1", "--extern"])
            .arg(format!("model={}", dir.join("libmodel.rlib").display()))
            .arg("-L")
            .arg(format!("dependency={}", libm.parent().unwrap().display()))
            .arg("-o")
            .arg(&exe)
            .arg(&main);
        run_checked(&mut build_main, "rustc (program)");
        let out = run_checked(&mut Command::new(&exe), "the program");
        let rows: Vec<Vec<f64>> = out
            .lines()
            .map(|l| l.split(' ').map(|v| v.parse().unwrap()).collect())
            .collect();
        assert_eq!(rows.len(), 40);
        // The std form is the same code with the same functions as the generated crate (and
        // Rust does not reassociate or contract floating point): bit for bit. libm's
        // sin/cos/sqrt are not std's to the last bit: the no_std form within 1e-12.
        let tol = if no_std { 1e-12 } else { 0.0 };
        let mut differing = 0;
        for (r, row) in rows.iter().enumerate() {
            let want = expected(row);
            assert_eq!(row.len(), want.len(), "row {r}: length");
            for (i, (a, b)) in row.iter().zip(&want).enumerate() {
                let scale = b.abs().max(1e-6);
                assert!(
                    (a - b).abs() <= tol * scale,
                    "{}: row {r}, value {i}: {a} vs {b}",
                    if no_std { "no_std" } else { "std" }
                );
                differing += usize::from(a != b);
            }
        }
        // The parameters really were changed: Params methods differ from the nominal ones.
        let nx = reference::NX;
        let start = nx + reference::NU + reference::ND + reference::NP;
        let nominal = &rows[0][start..start + nx];
        let per_block = nx
            + nx
            + nx * nx
            + nx * reference::NU
            + nx * reference::ND
            + reference::NQ * reference::NQ
            + 1;
        let with_params = &rows[0][start + per_block..start + per_block + nx];
        assert_ne!(nominal, with_params);
        eprintln!("no_std = {no_std}: {differing} values not bit-identical");
    }
}

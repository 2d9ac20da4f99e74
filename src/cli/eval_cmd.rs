//! `furuta eval`: JSON lines in, JSON lines out.

use crate::eval::{Builtin, Evaluable, Evaluation, SpecEvaluator};
use serde_json::{json, Value};
use std::io::{BufRead, Write};
use std::path::Path;

/// Runs `eval` over `input`; returns the exit code (1 if any line was bad).
pub fn run<R: BufRead, W: Write, E: Write>(
    model: &str,
    spec: Option<&Path>,
    input: R,
    mut out: W,
    mut err: E,
) -> i32 {
    let evaluable = match spec {
        Some(path) => match model_spec::compile_file(path) {
            Ok(m) => Evaluable::Spec(Box::new(SpecEvaluator::new(m))),
            Err(e) => {
                let _ = writeln!(err, "{e}");
                return 1;
            }
        },
        None => match Builtin::from_name(model) {
            Some(b) => Evaluable::Builtin(b),
            None => {
                let _ = writeln!(
                    err,
                    "--model: unknown model `{model}` (expected full, simplified or cartpole)"
                );
                return 1;
            }
        },
    };
    let mut bad = false;
    for (i, line) in crate::cli::lines(input).enumerate() {
        let lineno = i + 1;
        let answered = match line {
            Ok(crate::cli::Line::Text(l)) if l.trim().is_empty() => continue,
            Ok(crate::cli::Line::Text(l)) => answer(&evaluable, &l),
            Ok(crate::cli::Line::NotUtf8(msg)) => Err(msg),
            Err(e) => {
                let _ = writeln!(err, "line {lineno}: cannot read standard input: {e}");
                bad = true;
                break;
            }
        };
        // A bad line is answered in its place too (`{"line":N,"error":"..."}`), so that the
        // output lines stay in step with the input lines; the message also goes to stderr.
        let v = answered.unwrap_or_else(|msg| {
            let _ = writeln!(err, "line {lineno}: {msg}");
            bad = true;
            json!({ "line": lineno, "error": msg })
        });
        if let Err(e) = writeln!(out, "{v}").and_then(|_| out.flush()) {
            let _ = writeln!(
                err,
                "furuta eval: cannot write the answer to line {lineno} to standard output: {e}"
            );
            return 1;
        }
    }
    i32::from(bad)
}

fn numbers(v: &Value, field: &str) -> Result<Vec<f64>, String> {
    match v {
        Value::Number(n) => Ok(vec![n
            .as_f64()
            .ok_or_else(|| format!("`{field}` is not a finite number"))?]),
        Value::Array(a) => a
            .iter()
            .enumerate()
            .map(|(k, e)| {
                e.as_f64()
                    .ok_or_else(|| format!("`{field}[{k}]` is not a number"))
            })
            .collect(),
        _ => Err(format!("`{field}` must be a number or an array of numbers")),
    }
}

fn flat_or_matrix(m: &[Vec<f64>]) -> Value {
    if m.iter().all(|r| r.len() == 1) {
        json!(m.iter().map(|r| r[0]).collect::<Vec<_>>())
    } else {
        json!(m)
    }
}

fn answer(model: &Evaluable, line: &str) -> Result<Value, String> {
    let v: Value = serde_json::from_str(line).map_err(|e| format!("not valid JSON: {e}"))?;
    let obj = v
        .as_object()
        .ok_or("expected a JSON object like {\"x\":[...],\"u\":0,\"d\":0}")?;
    for k in obj.keys() {
        if !matches!(k.as_str(), "x" | "u" | "d") {
            return Err(format!("unknown field `{k}` (expected x, u, d)"));
        }
    }
    let dims = model.dims();
    let x = numbers(obj.get("x").ok_or("missing field `x`")?, "x")?;
    let u = match obj.get("u") {
        Some(v) => numbers(v, "u")?,
        None => vec![0.0; dims.nu],
    };
    let d = match obj.get("d") {
        Some(v) => numbers(v, "d")?,
        None => vec![0.0; dims.nd],
    };
    for (name, got, want) in [
        ("x", x.len(), dims.nx()),
        ("u", u.len(), dims.nu),
        ("d", d.len(), dims.nd),
    ] {
        if got != want {
            return Err(format!("`{name}` has {got} values, the model needs {want}"));
        }
    }
    if let Some(bad) = x.iter().chain(&u).chain(&d).find(|v| !v.is_finite()) {
        return Err(format!("non-finite value {bad}"));
    }
    let Evaluation {
        xdot,
        dfdx,
        dfdu,
        dfdd,
        mass,
        energy,
        y,
        dydx,
        dydu,
    } = model.eval(&x, &u, &d).ok_or("dimension mismatch")?;
    // A point where the model is not defined (a singular mass matrix, a division by zero):
    // said, not printed as JSON null.
    let named = [
        ("xdot", vec![xdot.clone()]),
        ("dfdx", dfdx.clone()),
        ("dfdu", dfdu.clone()),
        ("dfdd", dfdd.clone()),
        ("M", mass.clone()),
        ("energy", vec![vec![energy]]),
    ];
    for (what, m) in &named {
        for (i, row) in m.iter().enumerate() {
            if let Some(j) = row.iter().position(|v| !v.is_finite()) {
                let at = match (m.len(), row.len()) {
                    (1, 1) => String::new(),
                    (1, _) => format!("[{j}]"),
                    _ => format!("[{i}][{j}]"),
                };
                return Err(format!(
                    "the model is not finite at this point: {what}{at} = {}",
                    row[j]
                ));
            }
        }
    }
    Ok(json!({
        "xdot": xdot,
        "dfdx": dfdx,
        "dfdu": flat_or_matrix(&dfdu),
        "dfdd": flat_or_matrix(&dfdd),
        "M": mass,
        "energy": energy,
        "y": y,
        "dydx": dydx,
        "dydu": flat_or_matrix(&dydu),
    }))
}

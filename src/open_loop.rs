//! The open-loop plant (`furuta plant`): the plant under an input table, one output row per
//! integration step, so it can be checked against another simulator.

use std::path::{Path, PathBuf};

use generated::Model;

use crate::plant::{Disturbance, Plant, PlantError, PlantSettings};

/// An input table read from CSV: rows `t,tau1,tau2` sorted by strictly increasing time, each
/// row's values held until the next row's time (and the last row's to the end). Before the
/// first row the inputs are zero.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct InputTable {
    /// `(t, tau1, tau2)` rows.
    pub rows: Vec<(f64, f64, f64)>,
}

/// A refused input table: file, line and what is wrong (`FILE:LINE: ...`, or `FILE: ...`
/// for the file as a whole: it cannot be read, it has no rows).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}{}: {message}", file.display(), line_suffix(*line))]
pub struct InputTableError {
    /// The file.
    pub file: PathBuf,
    /// 1-based line (0: the file as a whole).
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

/// `:LINE`, or nothing for line 0 (the file as a whole).
fn line_suffix(line: usize) -> String {
    if line == 0 {
        String::new()
    } else {
        format!(":{line}")
    }
}

impl InputTable {
    /// Reads a CSV file (see [`InputTable::parse_csv`]).
    pub fn load(path: impl AsRef<Path>) -> Result<InputTable, InputTableError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| InputTableError {
            file: path.to_path_buf(),
            line: 0,
            message: format!("cannot read the input table: {e}"),
        })?;
        InputTable::parse_csv(&text, path)
    }

    /// Parses CSV text: an optional header `t,tau1,tau2`, then rows of three numbers. Blank
    /// lines and lines starting with `#` are skipped. `file` names the source in messages.
    pub fn parse_csv(text: &str, file: impl AsRef<Path>) -> Result<InputTable, InputTableError> {
        let file = file.as_ref();
        let err = |line: usize, message: String| InputTableError {
            file: file.to_path_buf(),
            line,
            message,
        };
        let mut rows: Vec<(f64, f64, f64)> = Vec::new();
        let mut seen_data = false;
        for (i, raw) in text.lines().enumerate() {
            let line_no = i + 1;
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            if !seen_data && fields.first().is_some_and(|f| f.parse::<f64>().is_err()) {
                if fields != ["t", "tau1", "tau2"] {
                    return Err(err(
                        line_no,
                        format!("expected the header `t,tau1,tau2`, found `{line}`"),
                    ));
                }
                seen_data = true;
                continue;
            }
            seen_data = true;
            if fields.len() != 3 {
                return Err(err(
                    line_no,
                    format!("expected 3 columns t,tau1,tau2, found {}", fields.len()),
                ));
            }
            let mut v = [0.0; 3];
            for (k, (slot, name)) in v.iter_mut().zip(["t", "tau1", "tau2"]).enumerate() {
                *slot = fields[k]
                    .parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| {
                        err(
                            line_no,
                            format!("column `{name}`: `{}` is not a finite number", fields[k]),
                        )
                    })?;
            }
            if let Some(&(t_prev, _, _)) = rows.last() {
                if v[0] <= t_prev {
                    return Err(err(
                        line_no,
                        format!(
                            "column `t`: times must increase strictly ({} after {t_prev})",
                            v[0]
                        ),
                    ));
                }
            }
            rows.push((v[0], v[1], v[2]));
        }
        if rows.is_empty() {
            return Err(err(0, "the input table has no rows".into()));
        }
        Ok(InputTable { rows })
    }

    /// `(tau1, tau2)` in effect at time `t`.
    pub fn at(&self, t: f64) -> (f64, f64) {
        let idx = self.rows.partition_point(|r| r.0 <= t);
        if idx == 0 {
            (0.0, 0.0)
        } else {
            let r = self.rows[idx - 1];
            (r.1, r.2)
        }
    }
}

/// One output row of the open-loop simulation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OpenLoopRow {
    /// Time \[s\].
    pub t: f64,
    /// The state at `t`.
    pub x: [f64; 4],
    /// The motor torque in effect from `t` on.
    pub tau1: f64,
    /// The disturbance torque in effect from `t` on.
    pub tau2: f64,
    /// The model's total energy at `t`.
    pub energy: f64,
}

/// The header of [`open_loop_csv`].
pub const OPEN_LOOP_CSV_HEADER: &str = "t,theta0,theta0_dot,theta1,theta1_dot,tau1,tau2,energy";

/// Simulates `model` from `x0` for `duration` seconds under `table`, with RK4 steps of at most
/// `dt` that never straddle a table row's time. Returns the row at `t = 0` and one row after
/// every integration step.
pub fn open_loop<M: Model<4, 1, 1>>(
    model: M,
    x0: [f64; 4],
    table: &InputTable,
    duration: f64,
    dt: f64,
) -> Result<Vec<OpenLoopRow>, PlantError> {
    if !(duration.is_finite() && duration >= 0.0) {
        return Err(PlantError::BadSetting {
            name: "duration",
            value: duration,
            why: "must be finite and >= 0",
        });
    }
    let tau2_schedule = Disturbance::Table(table.rows.iter().map(|r| (r.0, [r.2])).collect());
    let mut plant =
        Plant::new(model, x0, PlantSettings { dt })?.with_disturbance(tau2_schedule.clone());
    let row_at = |plant: &Plant<M, 4, 1, 1>, t: f64, x: [f64; 4]| {
        let (tau1, tau2) = table.at(t);
        OpenLoopRow {
            t,
            x,
            tau1,
            tau2,
            energy: plant.model().energy(&x),
        }
    };
    let mut out = vec![row_at(&plant, 0.0, x0)];
    // Segments between the table's times, each with its tau1 held.
    let mut cuts: Vec<f64> = table
        .rows
        .iter()
        .map(|r| r.0)
        .filter(|&t| t > 0.0 && t < duration)
        .collect();
    cuts.push(duration);
    let mut t0 = 0.0;
    for t1 in cuts {
        let (tau1, _) = table.at(t0);
        let mut steps = Vec::new();
        plant.advance_with(&[tau1], t1 - t0, |s| steps.push((s.t, s.x)))?;
        for (t, x) in steps {
            out.push(row_at(&plant, t, x));
        }
        t0 = t1;
    }
    Ok(out)
}

/// The rows as CSV with [`OPEN_LOOP_CSV_HEADER`] (numbers in shortest round-trip form).
pub fn open_loop_csv(rows: &[OpenLoopRow]) -> String {
    let mut out = String::with_capacity(120 * (rows.len() + 1));
    out.push_str(OPEN_LOOP_CSV_HEADER);
    out.push('\n');
    for r in rows {
        out.push_str(&format!(
            "{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?}\n",
            r.t, r.x[0], r.x[1], r.x[2], r.x[3], r.tau1, r.tau2, r.energy
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn input_table_parses_and_holds_values() {
        let t = InputTable::parse_csv(
            "t,tau1,tau2\n0,0.1,0\n\n# comment\n0.5, -0.1, 0.01\n",
            "in.csv",
        )
        .unwrap();
        assert_eq!(t.rows, vec![(0.0, 0.1, 0.0), (0.5, -0.1, 0.01)]);
        assert_eq!(t.at(-1.0), (0.0, 0.0));
        assert_eq!(t.at(0.0), (0.1, 0.0));
        assert_eq!(t.at(0.49), (0.1, 0.0));
        assert_eq!(t.at(0.5), (-0.1, 0.01));
        assert_eq!(t.at(9.0), (-0.1, 0.01));
        // Header is optional.
        assert_eq!(
            InputTable::parse_csv("0,1,2\n", "in.csv").unwrap().rows,
            vec![(0.0, 1.0, 2.0)]
        );
    }

    #[test]
    fn bad_input_tables_name_file_and_line() {
        let cases = [
            (
                "t,tau1\n0,1\n",
                "in.csv:1: expected the header `t,tau1,tau2`",
            ),
            ("t,tau1,tau2\n0,1\n", "in.csv:2: expected 3 columns"),
            (
                "t,tau1,tau2\n0,1,x\n",
                "in.csv:2: column `tau2`: `x` is not a finite number",
            ),
            (
                "0,1,0\n0.5,1,0\n0.5,2,0\n",
                "in.csv:3: column `t`: times must increase strictly",
            ),
            ("t,tau1,tau2\n", "in.csv: the input table has no rows"),
        ];
        for (text, expected) in cases {
            let e = InputTable::parse_csv(text, "in.csv")
                .unwrap_err()
                .to_string();
            assert!(e.starts_with(expected), "{e:?} vs {expected:?}");
        }
        let e = InputTable::load("no/such/input.csv")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("no/such/input.csv: cannot read"), "{e}");
    }
}

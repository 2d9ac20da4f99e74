//! The closed-loop log (one row per controller sample), its CSV form, and whole-or-nothing
//! file writes.

use std::io::Write;
use std::path::{Path, PathBuf};

/// One controller sample of a closed-loop run. The vectors are in the model's order
/// ([`LogLayout`]).
#[derive(Debug, Clone, PartialEq)]
pub struct LogRow {
    /// Time of the sample \[s\].
    pub t: f64,
    /// The plant's true state at `t`.
    pub x: Vec<f64>,
    /// The input applied over `[t, t + Ts)`.
    pub u: Vec<f64>,
    /// The disturbance at `t` (for the Furuta pendulum the torque `tau2` on the pendulum).
    pub d: Vec<f64>,
    /// The measured state (true state + noise).
    pub y: Vec<f64>,
    /// The state the controller used (the EKF's estimate, or `y` with the estimator off).
    pub x_hat: Vec<f64>,
    /// The estimated disturbance (0 with the estimator off).
    pub d_hat: Vec<f64>,
    /// The solver's status, as a short word without commas (e.g. `solved`, `max_iter`).
    pub status: String,
    /// Whether the controller's step succeeded (its own plan, not a fallback).
    pub ok: bool,
    /// Solver iterations (SQP and QP as the controller counts them).
    pub iterations: u32,
    /// Wall time of the controller's step \[us\]: from the estimate to the input, the
    /// preparation of the next step included.
    pub solve_us: f64,
    /// Wall time of the controller's work after the input (the online identification's fit),
    /// which the input does not wait for \[us\]; 0 when there is none.
    pub after_step_us: f64,
    /// Per state, the largest `|x_i|` of the plant over `[t, t + Ts]` at its integration steps
    /// (the plant can exceed a bound between samples where the controller does not look).
    pub peak_abs: Vec<f64>,
}

/// The names behind a log's vectors, and which per-interval peaks its CSV shows.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LogLayout {
    /// The model's name (the controller's; the plant has the same states).
    pub model: String,
    /// State names.
    pub state_names: Vec<String>,
    /// Input names.
    pub input_names: Vec<String>,
    /// Disturbance names.
    pub disturbance_names: Vec<String>,
    /// The states whose peaks get a CSV column `peak_abs_<name>` (the pendulum's rate and every
    /// bounded state), in state order.
    pub peak_columns: Vec<usize>,
}

impl LogLayout {
    /// The layout of the Furuta models' logs: states `theta0, theta0_dot, theta1, theta1_dot`,
    /// input `tau1`, disturbance `tau2`, the peak of `theta1_dot`.
    pub fn furuta() -> Self {
        let info = crate::models::info("furuta_simplified").expect("a registered model");
        LogLayout::new(info, vec![3])
    }

    /// The layout of a log of `model`, with the peaks of the states `peak_columns`.
    pub fn new(model: &crate::models::ModelInfo, peak_columns: Vec<usize>) -> Self {
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect();
        LogLayout {
            model: model.name.to_string(),
            state_names: names(model.state_names),
            input_names: names(model.input_names),
            disturbance_names: names(model.disturbance_names),
            peak_columns,
        }
    }

    /// The CSV column names of the inputs: `u` for a single input (the seed's name), else
    /// `u_<name>`.
    pub fn input_columns(&self) -> Vec<String> {
        if self.input_names.len() == 1 {
            vec!["u".to_string()]
        } else {
            self.input_names.iter().map(|n| format!("u_{n}")).collect()
        }
    }

    /// The CSV header of [`ClosedLoopLog::to_csv`]: `t`, the states, the inputs, the
    /// disturbances, `y_<state>`, `xhat_<state>`, `<disturbance>_hat`, `status`, `iterations`,
    /// `solve_us`, `after_step_us`, `peak_abs_<state>` for the [`LogLayout::peak_columns`].
    pub fn csv_header(&self) -> String {
        let mut h: Vec<String> = vec!["t".into()];
        h.extend(self.state_names.iter().cloned());
        h.extend(self.input_columns());
        h.extend(self.disturbance_names.iter().cloned());
        h.extend(self.state_names.iter().map(|n| format!("y_{n}")));
        h.extend(self.state_names.iter().map(|n| format!("xhat_{n}")));
        h.extend(self.disturbance_names.iter().map(|n| format!("{n}_hat")));
        h.extend(["status", "iterations", "solve_us", "after_step_us"].map(String::from));
        h.extend(
            self.peak_columns
                .iter()
                .map(|&i| format!("peak_abs_{}", self.state_names[i])),
        );
        h.join(",")
    }
}

/// A closed-loop run: the sample time, the names, and one row per sample.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ClosedLoopLog {
    /// Controller sample time \[s\].
    pub ts: f64,
    /// The names of the rows' vectors.
    pub layout: LogLayout,
    /// The rows, in time order.
    pub rows: Vec<LogRow>,
}

impl ClosedLoopLog {
    /// The log as CSV: [`LogLayout::csv_header`], then one line per row. Numbers are printed
    /// in Rust's shortest round-trip form, so reading them back gives the same `f64`s.
    pub fn to_csv(&self) -> String {
        let mut out = String::with_capacity(200 * (self.rows.len() + 1));
        out.push_str(&self.layout.csv_header());
        out.push('\n');
        let num = |v: &f64| format!("{v:?}");
        for r in &self.rows {
            let mut fields: Vec<String> = Vec::with_capacity(32);
            fields.push(num(&r.t));
            fields.extend(r.x.iter().map(num));
            fields.extend(r.u.iter().map(num));
            fields.extend(r.d.iter().map(num));
            fields.extend(r.y.iter().map(num));
            fields.extend(r.x_hat.iter().map(num));
            fields.extend(r.d_hat.iter().map(num));
            fields.push(r.status.replace([',', '\n', '\r'], "_"));
            fields.push(r.iterations.to_string());
            fields.push(format!("{:.1}", r.solve_us));
            fields.push(format!("{:.1}", r.after_step_us));
            fields.extend(
                self.layout
                    .peak_columns
                    .iter()
                    .map(|&i| num(&r.peak_abs[i])),
            );
            out.push_str(&fields.join(","));
            out.push('\n');
        }
        out
    }
}

/// Writes `contents` to `path` whole or not at all, when `path` is (or will be) a regular file:
/// into a temporary file in the same directory (`.NAME.tmp-PID`), with the mode of the file it
/// replaces, flushed and synced, then renamed over it (atomic on POSIX file systems). On error
/// the temporary file is removed and `path` is untouched.
///
/// A symbolic link is followed: its target is replaced, the link stays. Anything else that
/// exists at `path` and is not a regular file (a device such as `/dev/null`, a named pipe, a
/// terminal) is written through directly, never replaced. A file with several hard links is
/// replaced like any other (the other links keep the old contents).
pub fn write_atomic(path: impl AsRef<Path>, contents: &[u8]) -> std::io::Result<()> {
    let path = path.as_ref();
    let with_path =
        |e: std::io::Error| std::io::Error::new(e.kind(), format!("{}: {e}", path.display()));
    let target = resolve_symlinks(path).map_err(with_path)?;
    match std::fs::metadata(&target) {
        Ok(m) if m.is_dir() => Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("{}: is a directory, not a file", path.display()),
        )),
        Ok(m) if !m.is_file() => {
            // A device, a pipe, a socket: write to it, as a shell redirection would.
            let mut f = std::fs::OpenOptions::new()
                .write(true)
                .open(&target)
                .map_err(with_path)?;
            f.write_all(contents)
                .and_then(|_| f.flush())
                .map_err(with_path)
        }
        Ok(m) => replace_regular(&target, contents, Some(m.permissions())).map_err(with_path),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            replace_regular(&target, contents, None).map_err(with_path)
        }
        Err(e) => Err(with_path(e)),
    }
}

/// `path` with its symbolic links followed (the last component included; a dangling link gives
/// the path it points to, where the file will be created).
fn resolve_symlinks(path: &Path) -> std::io::Result<PathBuf> {
    let mut p = path.to_path_buf();
    for _ in 0..40 {
        match std::fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => {
                let to = std::fs::read_link(&p)?;
                p = match p.parent() {
                    Some(dir) if to.is_relative() => dir.join(to),
                    _ => to,
                };
            }
            _ => return Ok(p),
        }
    }
    Err(std::io::Error::other("too many levels of symbolic links"))
}

fn replace_regular(
    path: &Path,
    contents: &[u8],
    permissions: Option<std::fs::Permissions>,
) -> std::io::Result<()> {
    let name = path
        .file_name()
        .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file name"))?;
    let dir = path.parent().unwrap_or_else(|| Path::new(""));
    let tmp: PathBuf = dir.join(format!(
        ".{}.tmp-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        let mut options = std::fs::OpenOptions::new();
        options.write(true).create(true).truncate(true);
        #[cfg(unix)]
        if let Some(p) = &permissions {
            // Created with the old file's mode from the start: a mode-600 file's new contents
            // are never readable by others, not even for a moment.
            use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
            options.mode(p.mode() & 0o7777);
        }
        let mut file = options.open(&tmp)?;
        if let Some(p) = permissions {
            // The umask may have cleared bits of the mode given at creation.
            file.set_permissions(p)?;
        }
        file.write_all(contents)?;
        file.sync_all()?;
        drop(file);
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(t: f64) -> LogRow {
        LogRow {
            t,
            x: vec![0.1, -0.2, 3.0, 1e-17],
            u: vec![0.35],
            d: vec![0.0],
            y: vec![0.1, -0.2, 3.0, 0.0],
            x_hat: vec![0.1, -0.2, 3.0, 0.0],
            d_hat: vec![-1.5e-3],
            status: "max_iter, fallback".into(),
            ok: false,
            iterations: 3,
            solve_us: 41.25,
            after_step_us: 312.5,
            peak_abs: vec![0.1, 0.2, 3.0, 0.5],
        }
    }

    #[test]
    fn csv_has_the_header_and_round_trips_numbers() {
        let log = ClosedLoopLog {
            ts: 0.05,
            layout: LogLayout::furuta(),
            rows: vec![row(0.0), row(0.05)],
        };
        let csv = log.to_csv();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 3);
        // The Furuta log's columns, as they were before the log became generic.
        assert_eq!(
            lines[0],
            "t,theta0,theta0_dot,theta1,theta1_dot,u,tau2,\
             y_theta0,y_theta0_dot,y_theta1,y_theta1_dot,\
             xhat_theta0,xhat_theta0_dot,xhat_theta1,xhat_theta1_dot,tau2_hat,\
             status,iterations,solve_us,after_step_us,peak_abs_theta1_dot"
        );
        let header: Vec<&str> = lines[0].split(',').collect();
        let fields: Vec<&str> = lines[2].split(',').collect();
        assert_eq!(header.len(), fields.len());
        assert_eq!(fields[0].parse::<f64>().unwrap(), 0.05);
        assert_eq!(fields[4].parse::<f64>().unwrap(), 1e-17);
        assert_eq!(fields[15].parse::<f64>().unwrap(), -1.5e-3);
        assert_eq!(fields[16], "max_iter_ fallback");
        assert_eq!(fields[17], "3");
        assert_eq!(fields[18], "41.2");
        assert_eq!(fields[19], "312.5");
        assert_eq!(fields[20], "0.5");
    }

    #[test]
    fn atomic_write_replaces_whole_and_leaves_no_temporary() {
        let dir = std::env::temp_dir().join(format!("furuta-log-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("out.csv");
        write_atomic(&path, b"first").unwrap();
        write_atomic(&path, b"second, longer").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second, longer");
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
        // A directory that does not exist: an error naming the path, nothing written.
        let bad = dir.join("missing").join("out.csv");
        let e = write_atomic(&bad, b"x").unwrap_err();
        assert!(e.to_string().contains("missing"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

//! The closed-loop log (one row per controller sample), its CSV form, and whole-or-nothing
//! file writes.

use std::io::Write;
use std::path::{Path, PathBuf};

/// One controller sample of a closed-loop run.
#[derive(Debug, Clone, PartialEq)]
pub struct LogRow {
    /// Time of the sample \[s\].
    pub t: f64,
    /// The plant's true state at `t`.
    pub x: [f64; 4],
    /// The input applied over `[t, t + Ts)` [N m].
    pub u: f64,
    /// The disturbance torque on the pendulum at `t` [N m].
    pub tau2: f64,
    /// The measured state (true state + noise).
    pub y: [f64; 4],
    /// The state the controller used (the EKF's estimate, or `y` with the estimator off).
    pub x_hat: [f64; 4],
    /// The estimated disturbance (0 with the estimator off).
    pub tau2_hat: f64,
    /// The solver's status, as a short word without commas (e.g. `solved`, `max_iter`).
    pub status: String,
    /// Whether the controller's step succeeded (its own plan, not a fallback).
    pub ok: bool,
    /// Solver iterations (SQP and QP as the controller counts them).
    pub iterations: u32,
    /// Wall time of the controller's step \[us\].
    pub solve_us: f64,
    /// The largest |theta1_dot| of the plant over `[t, t + Ts]` at its integration steps (the
    /// plant can exceed a bound between samples where the controller does not look).
    pub peak_abs_theta1_dot: f64,
}

/// A closed-loop run: the sample time and one row per sample.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ClosedLoopLog {
    /// Controller sample time \[s\].
    pub ts: f64,
    /// The rows, in time order.
    pub rows: Vec<LogRow>,
}

/// The CSV header of [`ClosedLoopLog::to_csv`].
pub const CSV_HEADER: &str = "t,theta0,theta0_dot,theta1,theta1_dot,u,tau2,\
y_theta0,y_theta0_dot,y_theta1,y_theta1_dot,\
xhat_theta0,xhat_theta0_dot,xhat_theta1,xhat_theta1_dot,tau2_hat,\
status,iterations,solve_us,peak_abs_theta1_dot";

impl ClosedLoopLog {
    /// The log as CSV: [`CSV_HEADER`], then one line per row. Numbers are printed in Rust's
    /// shortest round-trip form, so reading them back gives the same `f64`s.
    pub fn to_csv(&self) -> String {
        let mut out = String::with_capacity(200 * (self.rows.len() + 1));
        out.push_str(CSV_HEADER);
        out.push('\n');
        for r in &self.rows {
            let mut fields: Vec<String> = Vec::with_capacity(20);
            fields.push(format!("{:?}", r.t));
            fields.extend(r.x.iter().map(|v| format!("{v:?}")));
            fields.push(format!("{:?}", r.u));
            fields.push(format!("{:?}", r.tau2));
            fields.extend(r.y.iter().map(|v| format!("{v:?}")));
            fields.extend(r.x_hat.iter().map(|v| format!("{v:?}")));
            fields.push(format!("{:?}", r.tau2_hat));
            fields.push(r.status.replace([',', '\n', '\r'], "_"));
            fields.push(r.iterations.to_string());
            fields.push(format!("{:.1}", r.solve_us));
            fields.push(format!("{:?}", r.peak_abs_theta1_dot));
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
            x: [0.1, -0.2, 3.0, 1e-17],
            u: 0.35,
            tau2: 0.0,
            y: [0.1, -0.2, 3.0, 0.0],
            x_hat: [0.1, -0.2, 3.0, 0.0],
            tau2_hat: -1.5e-3,
            status: "max_iter, fallback".into(),
            ok: false,
            iterations: 3,
            solve_us: 41.25,
            peak_abs_theta1_dot: 0.5,
        }
    }

    #[test]
    fn csv_has_the_header_and_round_trips_numbers() {
        let log = ClosedLoopLog {
            ts: 0.05,
            rows: vec![row(0.0), row(0.05)],
        };
        let csv = log.to_csv();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 3);
        assert!(lines[0].starts_with("t,theta0,theta0_dot,theta1,theta1_dot,u,tau2,"));
        let header: Vec<&str> = lines[0].split(',').collect();
        let fields: Vec<&str> = lines[2].split(',').collect();
        assert_eq!(header.len(), fields.len());
        assert_eq!(fields[0].parse::<f64>().unwrap(), 0.05);
        assert_eq!(fields[4].parse::<f64>().unwrap(), 1e-17);
        assert_eq!(fields[15].parse::<f64>().unwrap(), -1.5e-3);
        assert_eq!(fields[16], "max_iter_ fallback");
        assert_eq!(fields[17], "3");
        assert_eq!(fields[18], "41.2");
        assert_eq!(fields[19], "0.5");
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

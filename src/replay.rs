//! `results/index.html`: one self-contained replay page of closed-loop runs (no network: the
//! script, the style and the data are inline).
//!
//! The page lists the runs with the summary table and, for the selected run, animates a 3D
//! view of the arm turning in the horizontal plane and the pendulum swinging, with play,
//! pause, scrub and speed, and a time cursor moving along the state and input plots (the
//! reference and the bounds drawn). The seed's exact-settings run (`NAME-seed`) can be drawn
//! beside ours. The query string selects a run and a time, e.g.
//! `index.html?run=6.4-disturbance&t=1.0&paused=1` (see `assets/replay.js` for every key).
//!
//! The data is each run's samples at the controller's 50 ms (decimated to 50 ms if the
//! controller samples faster), with the plant's peak |theta1_dot| between samples, as JSON in
//! a `<script type="application/json">` block. [`update_index`] reads that block back, so
//! `furuta simulate` adds its run to the page `furuta run-all` left instead of replacing it.

use std::path::{Path, PathBuf};

use crate::closed_loop::metrics_context;
use crate::log::{write_atomic, ClosedLoopLog};
use crate::metrics::{markdown_table, Metrics};
use crate::scenario::Scenario;
use serde_json::{json, Value};

use crate::report::ReportError;

const SCRIPT: &str = include_str!("assets/replay.js");
const STYLE: &str = include_str!("assets/replay.css");
const DATA_OPEN: &str = "<script id=\"replay-data\" type=\"application/json\">";
const DATA_CLOSE: &str = "</script>";

/// The file name of the page.
pub const INDEX: &str = "index.html";

/// One run to put on the page.
#[derive(Debug, Clone, Copy)]
pub struct ReplayRun<'a> {
    /// The scenario as run (its name, reference, bounds, plant).
    pub scenario: &'a Scenario,
    /// The closed-loop log.
    pub log: &'a ClosedLoopLog,
    /// Its metrics (a row of the summary table).
    pub metrics: &'a Metrics,
}

fn round(v: f64, digits: i32) -> Value {
    if !v.is_finite() {
        return Value::Null;
    }
    let s = 10f64.powi(digits);
    let r = (v * s).round() / s;
    json!(if r == 0.0 { 0.0 } else { r })
}

/// The summary table's header cells and one row's cells, from the markdown table.
fn table_cells(name: &str, scenario: &Scenario, metrics: &Metrics) -> (Vec<String>, Vec<String>) {
    let md = markdown_table(&[(
        name.to_string(),
        metrics_context(scenario).bounds,
        metrics.clone(),
    )]);
    let mut lines = md.lines();
    let split = |l: &str| -> Vec<String> {
        l.trim()
            .trim_matches('|')
            .split('|')
            .map(|c| c.trim().to_string())
            .collect()
    };
    let header = lines.next().map(split).unwrap_or_default();
    let row = lines.nth(1).map(split).unwrap_or_default();
    (header, row)
}

/// The drawn lengths of the arm and the pendulum [m], from the plant's parameters.
fn lengths(scenario: &Scenario) -> (f64, f64) {
    let from = |names: &[&str], values: &[f64]| {
        let get = |n: &str| names.iter().position(|x| *x == n).map(|i| values[i]);
        (
            get("L1").unwrap_or(0.25),
            get("L2").or(get("l2").map(|l| 2.0 * l)).unwrap_or(0.25),
        )
    };
    match (
        scenario.plant_params(),
        crate::models::info(&scenario.plant.model),
    ) {
        (Ok(values), Some(info)) => from(info.parameter_names, &values),
        _ => (0.25, 0.25),
    }
}

/// One run's page data: the summary cells and the samples at 50 ms (every sample if the
/// controller is slower), each with the plant's largest |theta1_dot| up to the next kept one.
pub fn run_data(run: &ReplayRun<'_>) -> (Vec<String>, Value) {
    let s = run.scenario;
    let log = run.log;
    let step = if log.ts > 0.0 && log.ts < 0.05 {
        ((0.05 / log.ts).round() as usize).max(1)
    } else {
        1
    };
    let kept: Vec<usize> = (0..log.rows.len()).step_by(step).collect();
    let col = |f: &dyn Fn(usize) -> f64, d: i32| -> Value {
        Value::Array(kept.iter().map(|&i| round(f(i), d)).collect())
    };
    let rows = &log.rows;
    let peak = |i: usize| {
        rows[i..(i + step).min(rows.len())]
            .iter()
            .map(|r| r.peak_abs[3].max(r.x[3].abs()))
            .fold(0.0, f64::max)
    };
    let (columns, cells) = table_cells(&s.name, s, run.metrics);
    let (arm, pendulum) = lengths(s);
    let data = json!({
        "name": s.name,
        "description": s.description,
        "ts": log.ts * step as f64,
        "reference": s.controller.reference,
        "u_max": s.controller.u_max,
        "du_max": s.controller.du_max,
        "theta1_dot_max": s.state_bound("theta1_dot").map(|b| b.max),
        "pulse": s.disturbance.pulse.map(|p| json!({"start": p.start, "duration": p.duration, "magnitude": p.magnitude})),
        "arm": arm,
        "pendulum": pendulum,
        "t": col(&|i| rows[i].t, 4),
        "x": (0..4).map(|k| col(&|i| rows[i].x[k], 4)).collect::<Vec<_>>(),
        "u": col(&|i| rows[i].u[0], 5),
        "tau2": col(&|i| rows[i].d[0], 6),
        "tau2_hat": col(&|i| rows[i].d_hat[0], 6),
        "peak": col(&peak, 3),
        "cells": cells,
    });
    (columns, data)
}

/// The page for `runs` (data as [`run_data`] gives it) under the summary `columns`.
pub fn page(columns: &[String], runs: &[Value]) -> String {
    let data = json!({ "columns": columns, "runs": runs });
    // `</` never appears inside the JSON block (`<\/` is the same JSON string).
    let data = data.to_string().replace("</", "<\\/");
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
<title>furuta: closed-loop replay</title>\n<style>\n{STYLE}</style>\n</head>\n<body>\n\
<header><h1>Furuta pendulum: closed-loop replay</h1>\
<span class=\"muted\">{n} runs; generated by <code>furuta</code>, works offline</span></header>\n\
<main>\n<div id=\"errors\" data-count=\"0\"></div>\n\
<div class=\"controls\">\n\
<label for=\"run\">run</label> <select id=\"run\"></select>\n\
<label><input type=\"checkbox\" id=\"cmp\"> <span id=\"cmp-label\">beside</span></label>\n\
<button id=\"play\" type=\"button\">Play</button>\n\
<input id=\"scrub\" type=\"range\" min=\"0\" max=\"20\" step=\"0.01\" value=\"0\" aria-label=\"time\">\n\
<span id=\"time\"></span>\n\
<label for=\"speed\">speed</label> <select id=\"speed\">\
<option value=\"0.1\">0.1x</option><option value=\"0.25\">0.25x</option>\
<option value=\"0.5\">0.5x</option><option value=\"1\" selected>1x</option>\
<option value=\"2\">2x</option><option value=\"4\">4x</option></select>\n\
<label for=\"window\">plots</label> <select id=\"window\">\
<option value=\"0\" selected>whole run</option><option value=\"3\">first 3 s</option>\
<option value=\"5\">first 5 s</option></select>\n\
</div>\n<div id=\"desc\"></div>\n\
<div class=\"views\">\n\
<canvas id=\"view3d\" width=\"440\" height=\"540\"></canvas>\n\
<canvas id=\"plots\" width=\"760\" height=\"540\"></canvas>\n\
</div>\n\
<details open><summary>Summary (click a row to replay it)</summary>\
<div class=\"tablewrap\"><table id=\"summary\"></table></div></details>\n\
</main>\n{DATA_OPEN}{data}{DATA_CLOSE}\n<script>\n{SCRIPT}</script>\n</body>\n</html>\n",
        n = runs.len(),
    )
}

/// The summary columns and the runs' data of a page [`page`] wrote, or `None` if `html` is not
/// such a page.
pub fn read_page(html: &str) -> Option<(Vec<String>, Vec<Value>)> {
    let start = html.find(DATA_OPEN)? + DATA_OPEN.len();
    let len = html[start..].find(DATA_CLOSE)?;
    let v: Value = serde_json::from_str(&html[start..start + len]).ok()?;
    let columns = v
        .get("columns")?
        .as_array()?
        .iter()
        .map(|c| c.as_str().map(str::to_string))
        .collect::<Option<Vec<_>>>()?;
    let runs = v.get("runs")?.as_array()?.clone();
    Some((columns, runs))
}

fn write(dir: &Path, text: &str) -> Result<PathBuf, ReportError> {
    std::fs::create_dir_all(dir).map_err(|e| ReportError::Io(dir.to_path_buf(), e))?;
    let path = dir.join(INDEX);
    write_atomic(&path, text.as_bytes()).map_err(|e| ReportError::Io(path.clone(), e))?;
    Ok(path)
}

/// Writes `DIR/index.html` with exactly `runs` (whole or not at all) and returns its path.
pub fn write_index(dir: &Path, runs: &[ReplayRun<'_>]) -> Result<PathBuf, ReportError> {
    let mut columns = Vec::new();
    let mut data = Vec::new();
    for r in runs {
        let (c, d) = run_data(r);
        columns = c;
        data.push(d);
    }
    write(dir, &page(&columns, &data))
}

/// Writes `DIR/index.html`: the page of `from/index.html` with `run` added (replacing a run of
/// the same name; the other runs kept, in their order), or a page with `run` alone if `from`
/// has no readable page yet. `from` and `dir` may be the same folder.
pub fn update_index(from: &Path, dir: &Path, run: &ReplayRun<'_>) -> Result<PathBuf, ReportError> {
    let (columns, new) = run_data(run);
    let mut runs = std::fs::read_to_string(from.join(INDEX))
        .ok()
        .and_then(|html| read_page(&html))
        .filter(|(c, _)| *c == columns)
        .map(|(_, r)| r)
        .unwrap_or_default();
    let name = run.scenario.name.as_str();
    match runs
        .iter()
        .position(|r| r.get("name").and_then(Value::as_str) == Some(name))
    {
        Some(i) => runs[i] = new,
        None => runs.push(new),
    }
    write(dir, &page(&columns, &runs))
}

//! Figures of closed-loop runs, laid out like the seed's: the states (four stacked panels
//! theta0, theta0_dot, theta1, theta1_dot, with the reference dashed) and the input (tau1 with
//! its bound, and the disturbance tau2 with its estimate), as SVG and PNG. Several runs in one
//! figure compare them (6.3: Q2 against Q3).
//!
//! Drawing is done once, generically, by `plotters` on either backend: SVG text, or an RGB
//! buffer encoded as PNG with the `png` crate. Text in the PNG is rasterised by `ab_glyph` from
//! DejaVu Sans embedded in the binary (crate `dejavu`), so no system font is needed; the SVG
//! names the `sans-serif` family and lets the viewer pick the font.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;
use runtime::log::{write_atomic, ClosedLoopLog, LogRow};

/// A plotting or writing failure, with what was being drawn or written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlotError(pub String);

impl std::fmt::Display for PlotError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "plot: {}", self.0)
    }
}

impl std::error::Error for PlotError {}

fn err<E: std::fmt::Display>(what: &str) -> impl FnOnce(E) -> PlotError + '_ {
    move |e| PlotError(format!("{what}: {e}"))
}

/// One run to draw: a legend label and its log.
#[derive(Debug, Clone, Copy)]
pub struct Trace<'a> {
    /// The legend's label (e.g. `Q3`).
    pub label: &'a str,
    /// The run.
    pub log: &'a ClosedLoopLog,
}

/// Size of the states figure \[px\].
pub const STATES_SIZE: (u32, u32) = (900, 1000);
/// Size of the input figure \[px\].
pub const INPUT_SIZE: (u32, u32) = (900, 600);

const COLORS: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];
const REFERENCE: RGBColor = RGBColor(200, 30, 30);
const FONT: &str = "sans-serif";

/// Registers the embedded font with plotters (once per process). Both backends need it: the
/// layout of titles and legends measures text with it.
fn register_font() -> Result<(), PlotError> {
    static OK: OnceLock<bool> = OnceLock::new();
    let ok = *OK.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(PlotError(
            "the embedded DejaVu Sans font did not load".into(),
        ))
    }
}

fn time_range(traces: &[Trace<'_>]) -> (f64, f64) {
    let mut t1: f64 = 0.0;
    for tr in traces {
        if let Some(r) = tr.log.rows.last() {
            // The last input is held over one more sample.
            t1 = t1.max(r.t + tr.log.ts);
        }
    }
    (0.0, if t1 > 0.0 { t1 } else { 1.0 })
}

/// A padded range covering `values` (and `extra`), never empty.
fn value_range(values: impl Iterator<Item = f64>, extra: &[f64]) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values
        .chain(extra.iter().copied())
        .filter(|v| v.is_finite())
    {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let span = (hi - lo).max(1e-6 * (1.0 + hi.abs()));
    (lo - 0.08 * span, hi + 0.08 * span)
}

/// One drawn line: legend label, points, colour, dashed or solid.
struct Line(String, Vec<(f64, f64)>, RGBColor, bool);

/// One panel: each trace's series, optional dashed horizontal lines, a legend.
struct Panel<'a> {
    y_label: &'a str,
    legend: SeriesLabelPosition,
    series: Vec<Line>,
    hlines: Vec<(String, f64)>,
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel<'_>,
    t_range: (f64, f64),
    x_label: bool,
) -> Result<(), PlotError> {
    let hl: Vec<f64> = panel.hlines.iter().map(|h| h.1).collect();
    let (lo, hi) = value_range(
        panel.series.iter().flat_map(|s| s.1.iter().map(|p| p.1)),
        &hl,
    );
    let mut chart = ChartBuilder::on(area)
        .margin_left(10)
        .margin_right(20)
        .margin_top(8)
        .x_label_area_size(if x_label { 40 } else { 22 })
        .y_label_area_size(70)
        .build_cartesian_2d(t_range.0..t_range.1, lo..hi)
        .map_err(err("panel axes"))?;
    let mut mesh = chart.configure_mesh();
    mesh.y_desc(panel.y_label)
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 16))
        .light_line_style(RGBColor(235, 235, 235))
        .y_labels(6);
    if x_label {
        mesh.x_desc("t [s]");
    }
    mesh.draw().map_err(err("panel grid"))?;
    for (label, value) in &panel.hlines {
        let anno = chart
            .draw_series(DashedLineSeries::new(
                vec![(t_range.0, *value), (t_range.1, *value)],
                8,
                6,
                REFERENCE.stroke_width(1),
            ))
            .map_err(err("reference line"))?;
        if !label.is_empty() {
            anno.label(label.as_str())
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], REFERENCE));
        }
    }
    for Line(label, points, color, dashed) in &panel.series {
        let color = *color;
        let anno = if *dashed {
            chart
                .draw_series(DashedLineSeries::new(
                    points.iter().copied(),
                    4,
                    3,
                    color.stroke_width(2),
                ))
                .map_err(err("series"))?
        } else {
            chart
                .draw_series(LineSeries::new(
                    points.iter().copied(),
                    color.stroke_width(2),
                ))
                .map_err(err("series"))?
        };
        anno.label(label.as_str()).legend(move |(x, y)| {
            PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(2))
        });
    }
    chart
        .configure_series_labels()
        .position(panel.legend.clone())
        .label_font((FONT, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .draw()
        .map_err(err("legend"))?;
    Ok(())
}

fn states_panels<'a>(traces: &[Trace<'_>], reference: &[f64; 4]) -> Vec<Panel<'a>> {
    const NAMES: [&str; 4] = [
        "theta0 [rad]",
        "theta0_dot [rad/s]",
        "theta1 [rad]",
        "theta1_dot [rad/s]",
    ];
    (0..4)
        .map(|i| Panel {
            y_label: NAMES[i],
            // theta1 ends near the top of its panel (upright): keep its legend out of the way.
            legend: if i == 2 {
                SeriesLabelPosition::LowerRight
            } else {
                SeriesLabelPosition::UpperRight
            },
            series: traces
                .iter()
                .enumerate()
                .map(|(k, tr)| {
                    let pts = tr.log.rows.iter().map(|r| (r.t, r.x[i])).collect();
                    Line(tr.label.to_string(), pts, COLORS[k % COLORS.len()], false)
                })
                .collect(),
            hlines: vec![("reference".to_string(), reference[i])],
        })
        .collect()
}

/// A sampled signal held over each sample (zero-order hold), as the corners of its steps.
fn steps(log: &ClosedLoopLog, value: impl Fn(&LogRow) -> f64) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::with_capacity(2 * log.rows.len());
    for r in &log.rows {
        if let Some(&(_, prev)) = out.last() {
            out.push((r.t, prev));
        }
        out.push((r.t, value(r)));
    }
    if let Some(r) = log.rows.last() {
        out.push((r.t + log.ts, value(r)));
    }
    out
}

fn input_panels<'a>(
    traces: &[Trace<'_>],
    u_max: Option<f64>,
    show_estimate: bool,
) -> Vec<Panel<'a>> {
    let mut tau1 = Panel {
        y_label: "tau1 [N m]",
        legend: SeriesLabelPosition::UpperRight,
        series: Vec::new(),
        hlines: Vec::new(),
    };
    let mut tau2 = Panel {
        y_label: "tau2 [N m]",
        legend: SeriesLabelPosition::UpperRight,
        series: Vec::new(),
        hlines: Vec::new(),
    };
    if let Some(b) = u_max {
        tau1.hlines.push((format!("bound \u{b1}{b}"), b));
        tau1.hlines.push((String::new(), -b));
    }
    let many = traces.len() > 1;
    for (k, tr) in traces.iter().enumerate() {
        let c = COLORS[k % COLORS.len()];
        tau1.series
            .push(Line(tr.label.to_string(), steps(tr.log, |r| r.u), c, false));
        let name = |what: &str| {
            if many {
                format!("{what} ({})", tr.label)
            } else {
                what.to_string()
            }
        };
        tau2.series.push(Line(
            name("disturbance"),
            steps(tr.log, |r| r.tau2),
            c,
            false,
        ));
        if show_estimate {
            let dh = steps(tr.log, |r| r.tau2_hat);
            tau2.series.push(Line(
                name("estimate"),
                dh,
                COLORS[(k + 1) % COLORS.len()],
                true,
            ));
        }
    }
    vec![tau1, tau2]
}

fn draw_figure<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    panels: &[Panel<'_>],
    t_range: (f64, f64),
) -> Result<(), PlotError> {
    root.fill(&WHITE).map_err(err("background"))?;
    let body = root.titled(title, (FONT, 22)).map_err(err("title"))?;
    let areas = body.split_evenly((panels.len(), 1));
    for (i, (area, panel)) in areas.iter().zip(panels).enumerate() {
        draw_panel(area, panel, t_range, i + 1 == panels.len())?;
    }
    root.present().map_err(err("finishing the figure"))?;
    Ok(())
}

fn to_svg(
    size: (u32, u32),
    draw: impl FnOnce(DrawingArea<SVGBackend<'_>, Shift>) -> Result<(), PlotError>,
) -> Result<String, PlotError> {
    register_font()?;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        draw(root)?;
    }
    Ok(svg)
}

fn to_png(
    size: (u32, u32),
    draw: impl FnOnce(DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), PlotError>,
) -> Result<Vec<u8>, PlotError> {
    register_font()?;
    let mut rgb = vec![255u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        draw(root)?;
    }
    let mut png_bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut png_bytes, size.0, size.1);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(err("PNG header"))?;
        w.write_image_data(&rgb).map_err(err("PNG data"))?;
    }
    Ok(png_bytes)
}

/// Output format of a figure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// SVG text.
    Svg,
    /// PNG image.
    Png,
}

/// The states figure (theta0, theta0_dot, theta1, theta1_dot over time, reference dashed) of
/// one or more runs, as SVG text or PNG bytes.
pub fn states_figure(
    traces: &[Trace<'_>],
    reference: &[f64; 4],
    title: &str,
    format: Format,
) -> Result<Vec<u8>, PlotError> {
    let panels = states_panels(traces, reference);
    let t = time_range(traces);
    match format {
        Format::Svg => {
            to_svg(STATES_SIZE, |r| draw_figure(r, title, &panels, t)).map(String::into_bytes)
        }
        Format::Png => to_png(STATES_SIZE, |r| draw_figure(r, title, &panels, t)),
    }
}

/// The input figure (tau1 with the bound +-`u_max`, and the disturbance tau2 with, if
/// `show_estimate`, the EKF's estimate) of one or more runs, as SVG text or PNG bytes.
pub fn input_figure(
    traces: &[Trace<'_>],
    u_max: Option<f64>,
    show_estimate: bool,
    title: &str,
    format: Format,
) -> Result<Vec<u8>, PlotError> {
    let panels = input_panels(traces, u_max, show_estimate);
    let t = time_range(traces);
    match format {
        Format::Svg => {
            to_svg(INPUT_SIZE, |r| draw_figure(r, title, &panels, t)).map(String::into_bytes)
        }
        Format::Png => to_png(INPUT_SIZE, |r| draw_figure(r, title, &panels, t)),
    }
}

/// Writes `DIR/NAME-states.{svg,png}` and `DIR/NAME-input.{svg,png}` (each whole or not at
/// all) and returns their paths.
pub fn write_run_plots(
    dir: &Path,
    name: &str,
    traces: &[Trace<'_>],
    reference: &[f64; 4],
    u_max: Option<f64>,
    show_estimate: bool,
) -> Result<Vec<PathBuf>, PlotError> {
    let mut written = Vec::new();
    for format in [Format::Svg, Format::Png] {
        let ext = match format {
            Format::Svg => "svg",
            Format::Png => "png",
        };
        let states = states_figure(traces, reference, &format!("{name}: states"), format)?;
        let input = input_figure(
            traces,
            u_max,
            show_estimate,
            &format!("{name}: input and disturbance"),
            format,
        )?;
        for (kind, bytes) in [("states", states), ("input", input)] {
            let path = dir.join(format!("{name}-{kind}.{ext}"));
            write_atomic(&path, &bytes).map_err(err("writing a figure"))?;
            written.push(path);
        }
    }
    Ok(written)
}

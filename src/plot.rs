//! Figures of closed-loop runs, laid out like the seed's: the states (four stacked panels
//! theta0, theta0_dot, theta1, theta1_dot, with the reference dashed; the whole run on the
//! left and the first [`ZOOM_SECONDS`] beside it, where the swing-up happens) and the input
//! (tau1 with its bound, and the disturbance tau2 with its estimate; the same two columns),
//! as SVG and PNG. Several
//! runs in one figure compare them (6.3: Q2 against Q3).
//!
//! PNGs are 8-bit palette images (the 256 commonest colours; the rare anti-aliasing shades of
//! text mapped to the nearest), about 45 KB instead of 700 KB as RGB. Tick labels never read
//! `-0.0` ([`tick_label`]).
//!
//! Drawing is done once, generically, by `plotters` on either backend: SVG text, or an RGB
//! buffer encoded as PNG with the `png` crate. Text in the PNG is rasterised by `ab_glyph` from
//! DejaVu Sans embedded in the binary (crate `dejavu`), so no system font is needed; the SVG
//! names the `sans-serif` family and lets the viewer pick the font.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crate::log::{write_atomic, ClosedLoopLog, LogRow};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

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

/// Size of the states figure \[px\]: the whole run on the left, the first
/// [`ZOOM_SECONDS`] on the right.
pub const STATES_SIZE: (u32, u32) = (1200, 1000);
/// Width of the states figure's left column (the whole run) \[px\].
pub const STATES_MAIN_WIDTH: u32 = 760;
/// The span of the states figure's zoomed column \[s\].
pub const ZOOM_SECONDS: f64 = 3.0;
/// Size of the input figure \[px\] (the same two columns as the states figure).
pub const INPUT_SIZE: (u32, u32) = (1200, 600);

const COLORS: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];
const REFERENCE: RGBColor = RGBColor(200, 30, 30);
/// The font family every figure names (DejaVu Sans, embedded).
pub const FONT: &str = "sans-serif";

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
    if hi - lo <= 1e-9 * (1.0 + hi.abs()) {
        // A constant (a zero disturbance): a band around it, not a span of rounding errors
        // labelled to five digits.
        let pad = 0.1 * (1.0 + hi.abs());
        return (lo - pad, hi + pad);
    }
    let span = hi - lo;
    (lo - 0.08 * span, hi + 0.08 * span)
}

/// One drawn line: legend label, points, colour, dashed or solid.
struct Line(String, Vec<(f64, f64)>, RGBColor, bool);

/// One panel: each trace's series, optional dashed horizontal lines, a legend.
struct Panel<'a> {
    y_label: String,
    _names: std::marker::PhantomData<&'a str>,
    legend: SeriesLabelPosition,
    series: Vec<Line>,
    hlines: Vec<(String, f64)>,
}

/// The part of a line inside `t_range`, cut exactly at its ends (no point drawn outside the
/// panel, where the backend would pile them up on the border).
fn visible(points: &[(f64, f64)], t_range: (f64, f64)) -> Vec<(f64, f64)> {
    let (t0, t1) = t_range;
    let mut out = Vec::with_capacity(points.len());
    for (i, &(t, v)) in points.iter().enumerate() {
        if t >= t0 && t <= t1 {
            if out.is_empty() && i > 0 && points[i - 1].0 < t0 {
                let (ta, va) = points[i - 1];
                out.push((t0, va + (v - va) * (t0 - ta) / (t - ta)));
            }
            out.push((t, v));
        } else if t > t1 {
            if let Some(&(ta, va)) = i.checked_sub(1).map(|k| &points[k]) {
                if ta <= t1 && t > ta {
                    out.push((t1, va + (v - va) * (t1 - ta) / (t - ta)));
                }
            }
            break;
        }
    }
    out
}

/// Decimals for ticks about `span / 6` apart.
fn tick_digits(span: f64) -> usize {
    let step = span / 6.0;
    if !(step.is_finite() && step > 0.0) {
        return 1;
    }
    (-step.log10().floor()).clamp(0.0, 5.0) as usize
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel<'_>,
    t_range: (f64, f64),
    x_label: bool,
    legend: bool,
) -> Result<(), PlotError> {
    let hl: Vec<f64> = panel.hlines.iter().map(|h| h.1).collect();
    // The range of what is visible (a zoomed panel fills its height with its own span).
    let (lo, hi) = value_range(
        panel.series.iter().flat_map(|s| {
            s.1.iter()
                .filter(|p| p.0 >= t_range.0 && p.0 <= t_range.1)
                .map(|p| p.1)
        }),
        &hl,
    );
    let y_digits = tick_digits(hi - lo);
    // Below 1e-4 between ticks (an estimate near zero, zoomed) decimals would be cut to equal
    // labels: two significant digits in scientific form then.
    let y_scientific = (hi - lo) / 6.0 < 1e-4;
    // Two digits at most: a run that ends early (a diverged loop) has ticks 0.05 s apart.
    let x_digits = tick_digits(t_range.1 - t_range.0).min(2);
    let y_fmt = move |v: &f64| {
        if y_scientific && v.abs() > 1e-3 * (hi - lo) {
            format!("{v:.1e}")
        } else if y_scientific {
            "0".to_string()
        } else {
            tick_label(*v, y_digits)
        }
    };
    let x_fmt = move |v: &f64| tick_label(*v, x_digits);
    let mut chart = ChartBuilder::on(area)
        .margin_left(10)
        .margin_right(20)
        .margin_top(8)
        .x_label_area_size(if x_label { 40 } else { 22 })
        .y_label_area_size(70)
        .build_cartesian_2d(t_range.0..t_range.1, lo..hi)
        .map_err(err("panel axes"))?;
    let mut mesh = chart.configure_mesh();
    mesh.y_desc(panel.y_label.as_str())
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 16))
        .light_line_style(RGBColor(238, 238, 238))
        .max_light_lines(1)
        .y_labels(6)
        .y_label_formatter(&y_fmt)
        .x_label_formatter(&x_fmt);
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
        let points = &visible(points, t_range);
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
    if !legend {
        return Ok(());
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

/// The axis label of state `i` of a log: its name, with `[rad]` for an angle coordinate and
/// `[rad/s]` for its rate (other coordinates have no unit in the spec).
fn state_label(layout: &crate::log::LogLayout, i: usize) -> String {
    let name = &layout.state_names[i];
    let angles = crate::models::info(&layout.model).map(|m| m.angles);
    let is_angle = |n: &str| {
        angles.is_some_and(|a| {
            layout
                .state_names
                .iter()
                .position(|x| x == n)
                .is_some_and(|k| a.get(k).copied().unwrap_or(false))
        })
    };
    if is_angle(name) {
        format!("{name} [rad]")
    } else if name.strip_suffix("_dot").is_some_and(is_angle) {
        format!("{name} [rad/s]")
    } else {
        name.clone()
    }
}

fn states_panels<'a>(traces: &[Trace<'_>], reference: &[f64]) -> Vec<Panel<'a>> {
    let Some(first) = traces.first() else {
        return Vec::new();
    };
    let layout = &first.log.layout;
    let pendulum = crate::models::info(&layout.model)
        .and_then(|m| m.default_pendulum())
        .unwrap_or(2);
    (0..layout.state_names.len())
        .map(|i| Panel {
            y_label: state_label(layout, i),
            _names: std::marker::PhantomData,
            // theta1 ends near the top of its panel (upright): keep its legend out of the way.
            legend: if i == pendulum {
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
            hlines: vec![(
                "reference".to_string(),
                reference.get(i).copied().unwrap_or(0.0),
            )],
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
    let layout = traces.first().map(|t| &t.log.layout);
    let label = |names: Option<&Vec<String>>, fallback: &str| {
        let name = names
            .and_then(|n| n.first())
            .map_or(fallback, |n| n.as_str());
        // The Furuta pendulum's input and disturbance are torques.
        if name.starts_with("tau") {
            format!("{name} [N m]")
        } else {
            name.to_string()
        }
    };
    let mut tau1 = Panel {
        y_label: label(layout.map(|l| &l.input_names), "u"),
        _names: std::marker::PhantomData,
        legend: SeriesLabelPosition::UpperRight,
        series: Vec::new(),
        hlines: Vec::new(),
    };
    let mut tau2 = Panel {
        y_label: label(layout.map(|l| &l.disturbance_names), "d"),
        _names: std::marker::PhantomData,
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
        tau1.series.push(Line(
            tr.label.to_string(),
            steps(tr.log, |r| r.u[0]),
            c,
            false,
        ));
        let name = |what: &str| {
            if many {
                format!("{what} ({})", tr.label)
            } else {
                what.to_string()
            }
        };
        tau2.series.push(Line(
            name("disturbance"),
            steps(tr.log, |r| r.d[0]),
            c,
            false,
        ));
        if show_estimate {
            let dh = steps(tr.log, |r| r.d_hat[0]);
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

/// The states and input figures' layout: the whole run on the left, the first
/// [`ZOOM_SECONDS`] (the swing-up) on the right, each column titled.
fn draw_columns<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    panels: &[Panel<'_>],
    t_range: (f64, f64),
) -> Result<(), PlotError> {
    root.fill(&WHITE).map_err(err("background"))?;
    let body = root.titled(title, (FONT, 22)).map_err(err("title"))?;
    let (main, zoom) = body.split_horizontally(STATES_MAIN_WIDTH);
    let zoom_range = (t_range.0, t_range.1.min(ZOOM_SECONDS));
    for (col, range, legend, caption) in [
        (
            main,
            t_range,
            true,
            format!("whole run ({} s)", (t_range.1 * 100.0).round() / 100.0),
        ),
        (
            zoom,
            zoom_range,
            false,
            format!("first {ZOOM_SECONDS:.0} s (the swing-up)"),
        ),
    ] {
        let col = col.titled(&caption, (FONT, 16)).map_err(err("caption"))?;
        let areas = col.split_evenly((panels.len(), 1));
        for (i, (area, panel)) in areas.iter().zip(panels).enumerate() {
            draw_panel(area, panel, range, i + 1 == panels.len(), legend)?;
        }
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
    encode_indexed(&rgb, size)
}

/// An RGB image as an 8-bit palette PNG: the 256 most frequent colours (the figure's flat
/// colours and the commonest shades of its anti-aliased text), every other colour drawn as
/// the nearest of them. A figure has a few hundred colours, nearly all text edges, so this
/// keeps it legible at a fraction of the RGB file's size.
fn encode_indexed(rgb: &[u8], size: (u32, u32)) -> Result<Vec<u8>, PlotError> {
    use std::collections::HashMap;
    let mut counts: HashMap<[u8; 3], usize> = HashMap::new();
    for p in rgb.chunks_exact(3) {
        *counts.entry([p[0], p[1], p[2]]).or_default() += 1;
    }
    let mut by_count: Vec<([u8; 3], usize)> = counts.into_iter().collect();
    by_count.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    let palette: Vec<[u8; 3]> = by_count.iter().take(256).map(|c| c.0).collect();
    let mut index: HashMap<[u8; 3], u8> = palette
        .iter()
        .enumerate()
        .map(|(i, c)| (*c, i as u8))
        .collect();
    let nearest = |c: [u8; 3]| -> u8 {
        let d = |p: &[u8; 3]| {
            (0..3)
                .map(|k| (i32::from(p[k]) - i32::from(c[k])).pow(2))
                .sum::<i32>()
        };
        palette
            .iter()
            .enumerate()
            .min_by_key(|(_, p)| d(p))
            .map_or(0, |(i, _)| i as u8)
    };
    let mut data = Vec::with_capacity(rgb.len() / 3);
    for p in rgb.chunks_exact(3) {
        let c = [p[0], p[1], p[2]];
        let i = match index.get(&c) {
            Some(&i) => i,
            None => {
                let i = nearest(c);
                index.insert(c, i);
                i
            }
        };
        data.push(i);
    }
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, size.0, size.1);
        enc.set_color(png::ColorType::Indexed);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_palette(palette.concat());
        enc.set_compression(png::Compression::Best);
        enc.set_filter(png::FilterType::NoFilter);
        let mut w = enc.write_header().map_err(err("PNG header"))?;
        w.write_image_data(&data).map_err(err("PNG data"))?;
    }
    Ok(out)
}

/// An axis label for `v` with `digits` decimals, never `-0.0` (a tick at zero computed as a
/// tiny negative number reads `0.0`).
pub fn tick_label(v: f64, digits: usize) -> String {
    let s = format!("{v:.digits$}");
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_string()
    } else {
        s
    }
}

/// Draws a figure of `size` as SVG text (for other modules' figures, e.g. the sweep's).
pub fn svg_text(
    size: (u32, u32),
    draw: impl FnOnce(DrawingArea<SVGBackend<'_>, Shift>) -> Result<(), PlotError>,
) -> Result<String, PlotError> {
    to_svg(size, draw)
}

/// Draws a figure of `size` as PNG bytes (for other modules' figures, e.g. the sweep's).
pub fn png_bytes(
    size: (u32, u32),
    draw: impl FnOnce(DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), PlotError>,
) -> Result<Vec<u8>, PlotError> {
    to_png(size, draw)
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
    reference: &[f64],
    title: &str,
    format: Format,
) -> Result<Vec<u8>, PlotError> {
    let panels = states_panels(traces, reference);
    let t = time_range(traces);
    match format {
        Format::Svg => {
            to_svg(STATES_SIZE, |r| draw_columns(r, title, &panels, t)).map(String::into_bytes)
        }
        Format::Png => to_png(STATES_SIZE, |r| draw_columns(r, title, &panels, t)),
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
            to_svg(INPUT_SIZE, |r| draw_columns(r, title, &panels, t)).map(String::into_bytes)
        }
        Format::Png => to_png(INPUT_SIZE, |r| draw_columns(r, title, &panels, t)),
    }
}

/// Writes `DIR/NAME-states.{svg,png}` and `DIR/NAME-input.{svg,png}` (each whole or not at
/// all) and returns their paths.
pub fn write_run_plots(
    dir: &Path,
    name: &str,
    traces: &[Trace<'_>],
    reference: &[f64],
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

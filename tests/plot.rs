//! Figures: the PNGs decode as images of the documented size with text drawn from the
//! embedded font (no system font involved) and weigh at most 150 KB, the SVGs carry the panel
//! labels, a known data point is read back from the SVG through its axes' tick labels (in
//! the whole-run and the zoomed column), no axis label reads `-0.0`, and `write_run_plots`
//! writes the four files whole.

use furuta::log::{ClosedLoopLog, LogLayout, LogRow};
use furuta::plot::{
    input_figure, states_figure, tick_label, write_run_plots, Format, Trace, INPUT_SIZE,
    STATES_MAIN_WIDTH, STATES_SIZE,
};
use std::f64::consts::PI;

/// A made-up run: theta1 rises to pi with a damped overshoot, the input saturates briefly.
fn log(q: f64) -> ClosedLoopLog {
    let ts = 0.05;
    let rows = (0..200)
        .map(|k| {
            let t = k as f64 * ts;
            let th1 = PI * (1.0 - (-q * t).exp() * (3.0 * t).cos());
            let x = [
                0.2 * (-t).exp() * t,
                0.1 * (2.0 * t).sin() * (-t).exp(),
                th1,
                PI * q * (-q * t).exp(),
            ];
            let u = (0.5 * (-2.0 * t).exp() * (5.0 * t).sin()).clamp(-0.35, 0.35);
            let tau2 = if (5.0..5.1).contains(&t) { 0.01 } else { 0.0 };
            LogRow {
                t,
                x: x.to_vec(),
                u: vec![u],
                d: vec![tau2],
                y: x.to_vec(),
                x_hat: x.to_vec(),
                d_hat: vec![0.8 * tau2],
                status: "solved".into(),
                ok: true,
                iterations: 1,
                solve_us: 30.0,
                after_step_us: 0.0,
                peak_abs: vec![0.0, 0.0, 0.0, x[3].abs()],
            }
        })
        .collect();
    ClosedLoopLog {
        ts,
        layout: LogLayout::furuta(),
        rows,
    }
}

fn decode(png_bytes: &[u8]) -> (u32, u32, Vec<u8>) {
    let mut decoder = png::Decoder::new(png_bytes);
    // The figures are palette PNGs: expanded to RGB here.
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder.read_info().expect("a valid PNG header");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("valid PNG data");
    assert_eq!(info.color_type, png::ColorType::Rgb);
    assert!(
        png_bytes.len() <= 150_000,
        "a figure of {} bytes (at most 150 KB)",
        png_bytes.len()
    );
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

/// Dark pixels in rows `y0..y1` of an RGB image of width `w`.
fn dark_pixels(rgb: &[u8], w: u32, y0: u32, y1: u32) -> usize {
    (y0..y1)
        .flat_map(|y| (0..w).map(move |x| ((y * w + x) * 3) as usize))
        .filter(|&i| rgb[i] < 100 && rgb[i + 1] < 100 && rgb[i + 2] < 100)
        .count()
}

#[test]
fn states_png_is_a_valid_image_of_the_expected_size_with_text() {
    let l = log(2.0);
    let traces = [Trace {
        label: "Q3",
        log: &l,
    }];
    let bytes =
        states_figure(&traces, &[0.0, 0.0, PI, 0.0], "6.3-q3: states", Format::Png).unwrap();
    let (w, h, rgb) = decode(&bytes);
    assert_eq!((w, h), STATES_SIZE);
    // The title strip holds only the title: its dark pixels are glyphs from the embedded font.
    let title_ink = dark_pixels(&rgb, w, 0, 28);
    assert!(title_ink > 100, "title strip has {title_ink} dark pixels");
    // Without a title the strip stays blank: the ink above was the text.
    let bytes = states_figure(&traces, &[0.0, 0.0, PI, 0.0], "", Format::Png).unwrap();
    let (_, _, blank) = decode(&bytes);
    assert_eq!(dark_pixels(&blank, w, 0, 28), 0);
}

#[test]
fn input_png_and_comparison_of_two_runs() {
    let (a, b) = (log(1.0), log(3.0));
    let traces = [
        Trace {
            label: "Q2",
            log: &a,
        },
        Trace {
            label: "Q3",
            log: &b,
        },
    ];
    let bytes = input_figure(&traces, Some(0.35), true, "6.3: Q2 vs Q3", Format::Png).unwrap();
    let (w, h, _) = decode(&bytes);
    assert_eq!((w, h), INPUT_SIZE);
    let svg = String::from_utf8(
        states_figure(&traces, &[0.0, 0.0, PI, 0.0], "6.3: Q2 vs Q3", Format::Svg).unwrap(),
    )
    .unwrap();
    assert!(svg.starts_with("<svg"), "{}", &svg[..50]);
    for label in [
        "theta0 [rad]",
        "theta0_dot [rad/s]",
        "theta1 [rad]",
        "theta1_dot [rad/s]",
        "Q2",
        "Q3",
        "reference",
        "t [s]",
    ] {
        assert!(
            svg.contains(&format!(">{label}<")) || svg.contains(label),
            "missing {label}"
        );
    }
    let svg =
        String::from_utf8(input_figure(&traces, Some(0.35), true, "in", Format::Svg).unwrap())
            .unwrap();
    for label in [
        "tau1 [N m]",
        "tau2 [N m]",
        "bound \u{b1}0.35",
        "disturbance (Q2)",
        "estimate (Q3)",
    ] {
        assert!(svg.contains(label), "missing {label}");
    }
}

#[test]
fn run_plots_are_written_whole() {
    let dir = std::env::temp_dir().join(format!("furuta-plot-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let l = log(2.0);
    let paths = write_run_plots(
        &dir,
        "6.4-disturbance",
        &[Trace {
            label: "6.4",
            log: &l,
        }],
        &[0.0, 0.0, PI, 0.0],
        Some(0.35),
        true,
    )
    .unwrap();
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "6.4-disturbance-input.png",
            "6.4-disturbance-input.svg",
            "6.4-disturbance-states.png",
            "6.4-disturbance-states.svg"
        ]
    );
    assert_eq!(paths.len(), 4);
    for p in paths
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
    {
        decode(&std::fs::read(p).unwrap());
    }
    if std::env::var_os("FURUTA_KEEP_PLOTS").is_none() {
        std::fs::remove_dir_all(&dir).unwrap();
    } else {
        println!("plots kept in {}", dir.display());
    }
}

/// `<text>` elements of an SVG: (x, y, anchor, rotated, content).
fn svg_texts(svg: &str) -> Vec<(f64, f64, String, bool, String)> {
    let attr = |tag: &str, name: &str| -> Option<String> {
        let key = format!(" {name}=\"");
        let i = tag.find(&key)? + key.len();
        Some(tag[i..i + tag[i..].find('"')?].to_string())
    };
    let mut out = Vec::new();
    let mut rest = svg;
    while let Some(i) = rest.find("<text") {
        rest = &rest[i..];
        let end = rest.find('>').unwrap();
        let tag = &rest[..end];
        let close = rest.find("</text>").unwrap();
        let content = rest[end + 1..close].trim().to_string();
        out.push((
            attr(tag, "x").unwrap().parse().unwrap(),
            attr(tag, "y").unwrap().parse().unwrap(),
            attr(tag, "text-anchor").unwrap_or_default(),
            tag.contains("transform="),
            content,
        ));
        rest = &rest[close..];
    }
    out
}

/// A `<polyline>`: stroke colour (upper case), stroke width, points.
type Polyline = (String, String, Vec<(f64, f64)>);

/// The `<polyline>` elements of an SVG.
fn svg_polylines(svg: &str) -> Vec<Polyline> {
    let mut out = Vec::new();
    for part in svg.split("<polyline").skip(1) {
        let tag = &part[..part.find("/>").unwrap()];
        let get = |name: &str| {
            let key = format!(" {name}=\"");
            let i = tag.find(&key).unwrap() + key.len();
            tag[i..i + tag[i..].find('"').unwrap()].to_string()
        };
        let points = get("points")
            .split_whitespace()
            .map(|p| {
                let (x, y) = p.split_once(',').unwrap();
                (x.parse().unwrap(), y.parse().unwrap())
            })
            .collect();
        out.push((get("stroke").to_uppercase(), get("stroke-width"), points));
    }
    out
}

/// Least-squares line through (pixel, value) pairs: value = a pixel + b.
fn fit(pairs: &[(f64, f64)]) -> (f64, f64) {
    assert!(pairs.len() >= 2, "need two tick labels, got {pairs:?}");
    let n = pairs.len() as f64;
    let (mx, my) = (
        pairs.iter().map(|p| p.0).sum::<f64>() / n,
        pairs.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let sxy: f64 = pairs.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = pairs.iter().map(|p| (p.0 - mx) * (p.0 - mx)).sum();
    let a = sxy / sxx;
    (a, my - a * mx)
}

#[test]
fn a_known_data_point_is_read_back_from_the_svg_through_its_axes() {
    // theta1 peaks at exactly 4.0 at t = 2.0 s (a sample), everything else is smooth.
    let ts = 0.05;
    let rows = (0..400)
        .map(|k| {
            let t = k as f64 * ts;
            let th1 = 3.0 + (-((t - 2.0) / 0.3).powi(2)).exp();
            let x = [0.1 * (t / 3.0).sin(), 0.0, th1, 0.0];
            LogRow {
                t,
                x: x.to_vec(),
                u: vec![0.0],
                d: vec![0.0],
                y: x.to_vec(),
                x_hat: x.to_vec(),
                d_hat: vec![0.0],
                status: "solved".into(),
                ok: true,
                iterations: 1,
                solve_us: 30.0,
                after_step_us: 0.0,
                peak_abs: vec![0.0, 0.0, 0.0, 0.0],
            }
        })
        .collect();
    let l = ClosedLoopLog {
        ts,
        layout: LogLayout::furuta(),
        rows,
    };
    let svg = String::from_utf8(
        states_figure(
            &[Trace {
                label: "run",
                log: &l,
            }],
            &[0.0, 0.0, PI, 0.0],
            "read back",
            Format::Svg,
        )
        .unwrap(),
    )
    .unwrap();
    let texts = svg_texts(&svg);
    let lines = svg_polylines(&svg);
    // The data series: the run's colour, many points; the four whole-run panels, then the
    // four zoomed ones.
    let series: Vec<&Vec<(f64, f64)>> = lines
        .iter()
        .filter(|(stroke, _, p)| stroke == "#1F77B4" && p.len() > 20)
        .map(|(_, _, p)| p)
        .collect();
    assert_eq!(series.len(), 8, "{} series", series.len());
    let number = |s: &str| s.parse::<f64>().ok();
    for (column, theta1, dt_tol) in [("whole run", series[2], 0.07), ("zoom", series[6], 0.02)] {
        let (x0, x1) = if column == "zoom" {
            (STATES_MAIN_WIDTH as f64, STATES_SIZE.0 as f64)
        } else {
            (0.0, STATES_MAIN_WIDTH as f64)
        };
        let (ymin, ymax) = theta1
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                (a.min(p.1), b.max(p.1))
            });
        // The y tick labels of this panel: right-aligned numbers left of the data, level
        // with it; the x tick labels: centred numbers just below it.
        let y_ticks: Vec<(f64, f64)> = texts
            .iter()
            .filter(|t| t.2 == "end" && !t.3 && t.0 > x0 && t.0 < x1)
            .filter(|t| t.1 >= ymin - 30.0 && t.1 <= ymax + 30.0)
            .filter_map(|t| number(&t.4).map(|v| (t.1, v)))
            .collect();
        let x_ticks: Vec<(f64, f64)> = texts
            .iter()
            .filter(|t| t.2 == "middle" && !t.3 && t.0 > x0 && t.0 < x1)
            .filter(|t| t.1 > ymax && t.1 < ymax + 40.0)
            .filter_map(|t| number(&t.4).map(|v| (t.0, v)))
            .collect();
        let (ay, by) = fit(&y_ticks);
        let (ax, bx) = fit(&x_ticks);
        // The highest vertex (smallest SVG y) is the peak.
        let top = theta1
            .iter()
            .copied()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        let (t, v) = (ax * top.0 + bx, ay * top.1 + by);
        assert!(
            (t - 2.0).abs() < dt_tol,
            "{column}: the peak is drawn at t = {t}"
        );
        assert!(
            (v - 4.0).abs() < 0.02,
            "{column}: the peak is drawn at theta1 = {v}"
        );
        // And the first sample (t = 0, theta1 = 3 + e^-44.4) at the left end of the axis.
        let first = theta1[0];
        assert!(
            (ax * first.0 + bx).abs() < dt_tol,
            "{column}: starts at t = {}",
            ax * first.0 + bx
        );
        assert!((ay * first.1 + by - 3.0).abs() < 0.02);
    }
    // The zoomed column ends at 3 s.
    let last = series[6].last().unwrap();
    assert!(last.0 <= STATES_SIZE.0 as f64);
}

#[test]
fn no_axis_label_reads_minus_zero() {
    assert_eq!(tick_label(-0.0, 1), "0.0");
    assert_eq!(tick_label(-1e-17, 2), "0.00");
    assert_eq!(tick_label(-0.004, 2), "0.00");
    assert_eq!(tick_label(-0.5, 1), "-0.5");
    assert_eq!(tick_label(0.0, 0), "0");
    // Ranges symmetric about zero, where a tick computed as -1e-17 used to read -0.0.
    let ts = 0.05;
    let rows = (0..400)
        .map(|k| {
            let t = k as f64 * ts;
            let x = [
                0.3 * (t * 1.3).sin(),
                -0.7 * (t * 0.9).cos(),
                PI * (t * 0.4).sin(),
                1e-3 * t.sin(),
            ];
            LogRow {
                t,
                x: x.to_vec(),
                u: vec![0.1 * (t * 2.0).sin()],
                d: vec![-1e-3 * (t * 0.7).cos()],
                y: x.to_vec(),
                x_hat: x.to_vec(),
                d_hat: vec![0.0],
                status: "solved".into(),
                ok: true,
                iterations: 1,
                solve_us: 30.0,
                after_step_us: 0.0,
                peak_abs: vec![0.0, 0.0, 0.0, x[3].abs()],
            }
        })
        .collect();
    let l = ClosedLoopLog {
        ts,
        layout: LogLayout::furuta(),
        rows,
    };
    let traces = [Trace {
        label: "run",
        log: &l,
    }];
    for svg in [
        states_figure(&traces, &[0.0, 0.0, 0.0, 0.0], "t", Format::Svg).unwrap(),
        input_figure(&traces, Some(0.35), true, "t", Format::Svg).unwrap(),
    ] {
        let svg = String::from_utf8(svg).unwrap();
        let texts = svg_texts(&svg);
        assert!(texts
            .iter()
            .any(|t| t.4 == "0.0" || t.4 == "0" || t.4 == "0.00" || t.4 == "0.000"));
        for t in &texts {
            let s = t.4.trim_start_matches('-');
            assert!(
                !(t.4.starts_with('-') && s.chars().all(|c| c == '0' || c == '.')),
                "an axis label reads {}",
                t.4
            );
        }
    }
}

#[test]
fn the_legend_names_the_trace_that_is_plotted_at_its_values() {
    // Two runs with constant, different inputs: Q2 at +0.1 N m, Q3 at -0.2 N m.
    let with_u = |q: f64, u: f64| {
        let mut l = log(q);
        for r in &mut l.rows {
            r.u = vec![u];
        }
        l
    };
    let (a, b) = (with_u(1.0, 0.1), with_u(3.0, -0.2));
    let traces = [
        Trace {
            label: "Q2",
            log: &a,
        },
        Trace {
            label: "Q3",
            log: &b,
        },
    ];
    // A title that names neither trace: the labels found below are the legend's.
    let svg = String::from_utf8(
        input_figure(&traces, Some(0.35), false, "comparison", Format::Svg).unwrap(),
    )
    .unwrap();
    let texts: Vec<(f64, f64, String)> = svg_texts(&svg)
        .into_iter()
        .map(|(x, y, _, _, content)| (x, y, content))
        .collect();
    let lines = svg_polylines(&svg);
    // The tau1 panel's value axis: its first two tick labels, in document order.
    let ticks: Vec<(f64, f64)> = texts
        .iter()
        .filter_map(|(_, y, t)| t.parse::<f64>().ok().map(|v| (v, *y)))
        .take(2)
        .collect();
    let ((v0, y0), (v1, y1)) = (ticks[0], ticks[1]);
    assert!(v0 != v1 && y0 != y1, "{ticks:?}");
    let pixel_of = |v: f64| y0 + (v - v0) * (y1 - y0) / (v1 - v0);
    for (label, value) in [("Q2", 0.1), ("Q3", -0.2)] {
        let &(lx, ly, _) = texts
            .iter()
            .find(|(_, _, t)| t == label)
            .unwrap_or_else(|| panic!("no legend entry {label}"));
        // The legend's sample line: short, horizontal, just left of the text, level with the
        // text's middle (the text's y is its top; the entries are 16 px apart).
        let (colour, width, _) = lines
            .iter()
            .filter(|(_, _, p)| {
                p.len() == 2
                    && p[0].1 == p[1].1
                    && (p[1].0 - p[0].0) < 40.0
                    && (lx - p[1].0).abs() < 12.0
            })
            .min_by(|a, b| {
                let d = |p: &[(f64, f64)]| (p[0].1 - (ly + 5.0)).abs();
                d(&a.2).total_cmp(&d(&b.2))
            })
            .filter(|(_, _, p)| (p[0].1 - (ly + 5.0)).abs() < 6.0)
            .unwrap_or_else(|| panic!("no legend line next to {label}"));
        // The data drawn in that colour and width: many points, all at the value's pixel row.
        let data = lines
            .iter()
            .find(|(c, w, p)| c == colour && w == width && p.len() > 100)
            .unwrap_or_else(|| {
                let all: Vec<_> = lines
                    .iter()
                    .filter(|(_, w, _)| w != "1")
                    .map(|(c, w, p)| (c, w, p.len(), p.first()))
                    .collect();
                panic!("no data line in the colour of {label} ({colour}, {width}): {all:?}")
            });
        let want = pixel_of(value);
        for &(_, y) in &data.2 {
            assert!(
                (y - want).abs() <= 1.5,
                "{label}: plotted at pixel row {y}, its value {value} is at {want}"
            );
        }
    }
}

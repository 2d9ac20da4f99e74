//! The replay page (`results/index.html`) in a real browser: Debian's headless Chromium.
//!
//! The page is written from short closed-loop runs (6.2 and its seed-settings run, 3 s), then
//! opened from the file system with `--dump-dom` (after its script has run) and
//! `--screenshot`, with the time in the query string. Checked: it loads offline and its script
//! runs without an uncaught error; playing, it advances with the page's (virtual) time at the
//! speed asked for, and stays put when paused (the page writes them into `<div id="errors">`, and a page
//! whose data is broken is seen to report one); the drawn pendulum tip moves between t = 0 and
//! t = 1 s; the screenshot is not blank and shows the pendulum's bob where the page says it
//! drew it.
//!
//! Chromium must be installed (`.ci/run` installs Debian's `chromium`); without it these tests
//! FAIL, saying so, unless `FURUTA_SKIP_BROWSER_TESTS=1` opts out. `FURUTA_CHROMIUM` names
//! another binary.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;

use furuta::cli::sim_cmd::simulate_scenario;
use furuta::replay::{write_index, ReplayRun};
use furuta::scenario::Scenario;

static COUNTER: AtomicUsize = AtomicUsize::new(0);

fn scratch(what: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "furuta-browser-{}-{}-{what}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::SeqCst)
    ));
    std::fs::create_dir_all(&dir).expect("a scratch directory");
    dir
}

/// The browser, or `None` when the tests are explicitly opted out of.
fn chromium() -> Option<PathBuf> {
    if std::env::var("FURUTA_SKIP_BROWSER_TESTS").is_ok_and(|v| v == "1") {
        eprintln!("browser tests skipped: FURUTA_SKIP_BROWSER_TESTS=1");
        return None;
    }
    let candidates: Vec<String> = match std::env::var("FURUTA_CHROMIUM") {
        Ok(p) => vec![p],
        Err(_) => vec!["chromium".into(), "chromium-browser".into()],
    };
    for c in &candidates {
        if Command::new(c)
            .arg("--version")
            .output()
            .is_ok_and(|o| o.status.success())
        {
            return Some(PathBuf::from(c));
        }
    }
    panic!(
        "no headless Chromium found (tried {candidates:?}): install it with \
         `apt-get update && apt-get install -y chromium` (.ci/run does), point FURUTA_CHROMIUM \
         at a binary, or set FURUTA_SKIP_BROWSER_TESTS=1 to skip these tests"
    );
}

/// The page of a 3 s 6.2 run and its seed-settings run, written once per test process.
fn page() -> &'static Path {
    static PAGE: OnceLock<PathBuf> = OnceLock::new();
    PAGE.get_or_init(|| {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut s = Scenario::load(root.join("scenarios/6.2-input-bounds.toml")).unwrap();
        s.duration = 3.0;
        let runs: Vec<_> = [s.clone(), s.with_seed_settings()]
            .iter()
            .map(|s| simulate_scenario(s, false).unwrap())
            .collect();
        let replay: Vec<ReplayRun<'_>> = runs
            .iter()
            .map(|r| ReplayRun {
                scenario: &r.scenario,
                log: &r.log,
                metrics: &r.metrics,
            })
            .collect();
        write_index(&scratch("page"), &replay).unwrap()
    })
}

fn url(page: &Path, query: &str) -> String {
    format!("file://{}?{query}", page.display())
}

fn base_args(cmd: &mut Command, profile: &Path) {
    cmd.args([
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        "--force-device-scale-factor=1",
    ])
    .arg(format!("--user-data-dir={}", profile.display()));
}

/// The DOM after the page's script ran, and the browser's log (console messages included).
fn dump_dom(browser: &Path, url: &str) -> (String, String) {
    dump_dom_after(browser, url, 3000)
}

/// [`dump_dom`] after `budget_ms` of the page's (virtual) time.
fn dump_dom_after(browser: &Path, url: &str, budget_ms: u32) -> (String, String) {
    let profile = scratch("profile");
    let mut cmd = Command::new(browser);
    base_args(&mut cmd, &profile);
    let out = cmd
        .args([
            "--window-size=1280,900",
            "--enable-logging=stderr",
            "--v=0",
            "--dump-dom",
        ])
        .arg(format!("--virtual-time-budget={budget_ms}"))
        .arg(url)
        .output()
        .expect("chromium runs");
    let _ = std::fs::remove_dir_all(&profile);
    assert!(out.status.success(), "chromium --dump-dom failed: {out:?}");
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn screenshot(browser: &Path, url: &str, size: (u32, u32)) -> Vec<u8> {
    let dir = scratch("shot");
    let file = dir.join("shot.png");
    let mut cmd = Command::new(browser);
    base_args(&mut cmd, &dir.join("profile"));
    let out = cmd
        .arg(format!("--window-size={},{}", size.0, size.1))
        .arg(format!("--screenshot={}", file.display()))
        .arg(url)
        .output()
        .expect("chromium runs");
    assert!(
        out.status.success(),
        "chromium --screenshot failed: {out:?}"
    );
    let bytes = std::fs::read(&file).expect("chromium wrote the screenshot");
    let _ = std::fs::remove_dir_all(&dir);
    bytes
}

/// The value of attribute `name` on the `<body>` tag of a dumped DOM.
fn body_attr(dom: &str, name: &str) -> Option<String> {
    let start = dom.find("<body")?;
    let tag = &dom[start..start + dom[start..].find('>')?];
    let key = format!(" {name}=\"");
    let i = tag.find(&key)? + key.len();
    Some(tag[i..i + tag[i..].find('"')?].to_string())
}

fn body_number(dom: &str, name: &str) -> f64 {
    body_attr(dom, name)
        .unwrap_or_else(|| panic!("<body> has no {name} attribute"))
        .parse()
        .unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// The `<div id="errors" data-count="N">` count and its text.
fn page_errors(dom: &str) -> (usize, String) {
    let key = "<div id=\"errors\" data-count=\"";
    let i = dom.find(key).expect("the page has its error marker") + key.len();
    let count: usize = dom[i..i + dom[i..].find('"').unwrap()].parse().unwrap();
    let body = &dom[i..];
    let text_start = body.find('>').unwrap() + 1;
    let text = &body[text_start..text_start + body[text_start..].find("</div>").unwrap()];
    (count, text.to_string())
}

fn uncaught(log: &str) -> Vec<&str> {
    log.lines()
        .filter(|l| l.contains("Uncaught") || (l.contains("CONSOLE") && l.contains("rror")))
        .collect()
}

#[test]
fn page_loads_offline_without_errors_and_the_pendulum_moves() {
    let Some(browser) = chromium() else { return };
    let page = page();
    let html = std::fs::read_to_string(page).unwrap();
    for remote in ["http://", "https://", "//cdn", "src=\"", "href=\""] {
        assert!(
            !html.contains(remote),
            "the page refers to something outside itself: {remote}"
        );
    }
    let mut tips = Vec::new();
    for t in ["0", "1.0"] {
        let (dom, log) = dump_dom(
            &browser,
            &url(page, &format!("run=6.2-input-bounds&t={t}&paused=1")),
        );
        assert_eq!(
            body_attr(&dom, "data-ready").as_deref(),
            Some("1"),
            "the page's script did not finish drawing at t = {t}: {}",
            &dom[..dom.len().min(2000)]
        );
        let (count, text) = page_errors(&dom);
        assert_eq!(count, 0, "the page reported errors at t = {t}: {text}");
        assert!(
            uncaught(&log).is_empty(),
            "console errors: {:?}",
            uncaught(&log)
        );
        assert_eq!(
            body_attr(&dom, "data-run").as_deref(),
            Some("6.2-input-bounds")
        );
        assert!((body_number(&dom, "data-t") - t.parse::<f64>().unwrap()).abs() < 1e-9);
        tips.push((
            body_number(&dom, "data-tip-x"),
            body_number(&dom, "data-tip-y"),
        ));
    }
    let (a, b) = (tips[0], tips[1]);
    let moved = ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt();
    // Hanging at t = 0, nearly upright at t = 1 s: the tip rises by about two pendulum lengths.
    assert!(
        moved > 100.0,
        "the pendulum's tip moved {moved:.1} px: {a:?} -> {b:?}"
    );
    assert!(b.1 < a.1 - 100.0, "the tip did not rise: {a:?} -> {b:?}");
}

#[test]
fn the_animation_advances_with_time_and_speed_and_stays_when_paused() {
    let Some(browser) = chromium() else { return };
    let page = page();
    // Playing from t = 0 for 1.5 s of the page's (virtual) time, at 1x and at 2x.
    let (dom, _) = dump_dom_after(&browser, &url(page, "run=6.2-input-bounds&t=0"), 1500);
    assert_eq!(page_errors(&dom).0, 0, "{}", page_errors(&dom).1);
    let t1 = body_number(&dom, "data-t");
    assert!(
        (1.0..=2.0).contains(&t1),
        "after 1.5 s at 1x the page shows t = {t1}"
    );
    let (dom, _) = dump_dom_after(
        &browser,
        &url(page, "run=6.2-input-bounds&t=0&speed=2"),
        1000,
    );
    let t2 = body_number(&dom, "data-t");
    assert!(
        (1.5..=2.6).contains(&t2),
        "after 1 s at 2x the page shows t = {t2}"
    );
    // Paused, the same budget leaves it where the query put it.
    let (dom, _) = dump_dom_after(
        &browser,
        &url(page, "run=6.2-input-bounds&t=0.4&paused=1"),
        1500,
    );
    assert_eq!(body_number(&dom, "data-t"), 0.4);
}

#[test]
fn the_seed_run_is_selectable_beside_ours() {
    let Some(browser) = chromium() else { return };
    let (dom, _) = dump_dom(
        &browser,
        &url(page(), "run=6.2-input-bounds-seed&t=1&paused=1&cmp=1"),
    );
    assert_eq!(page_errors(&dom).0, 0, "{}", page_errors(&dom).1);
    assert_eq!(
        body_attr(&dom, "data-run").as_deref(),
        Some("6.2-input-bounds-seed")
    );
    assert!(
        dom.contains("beside: 6.2-input-bounds<"),
        "no partner run offered"
    );
}

#[test]
fn a_broken_page_reports_its_error() {
    let Some(browser) = chromium() else { return };
    // The error marker is what the other tests read: show it catches a script failure.
    let html = std::fs::read_to_string(page()).unwrap();
    let start = html.find("<script id=\"replay-data\"").unwrap();
    let open_end = start + html[start..].find('>').unwrap() + 1;
    let close = open_end + html[open_end..].find("</script>").unwrap();
    let broken = format!(
        "{}{{\"columns\":[],\"runs\":[{{\"name\":\"x\"}}]}}{}",
        &html[..open_end],
        &html[close..]
    );
    let dir = scratch("broken");
    let file = dir.join("index.html");
    std::fs::write(&file, broken).unwrap();
    let (dom, _) = dump_dom(&browser, &url(&file, "paused=1"));
    let (count, text) = page_errors(&dom);
    assert!(
        count >= 1 && text.contains("error"),
        "no error reported: {count} {text:?}"
    );
}

#[test]
fn screenshot_is_not_blank_and_shows_the_pendulum_where_the_page_drew_it() {
    let Some(browser) = chromium() else { return };
    let size = (1280, 720);
    let u = url(page(), "run=6.2-input-bounds&t=1.0&paused=1");
    let png_bytes = screenshot(&browser, &u, size);
    let decoder = png::Decoder::new(png_bytes.as_slice());
    let mut reader = decoder.read_info().expect("a PNG");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("PNG data");
    let channels = info.color_type.samples();
    assert!(
        channels >= 3,
        "unexpected colour type {:?}",
        info.color_type
    );
    assert_eq!((info.width, info.height), size);
    let px = |x: u32, y: u32| -> [u8; 3] {
        let i = (y as usize * info.width as usize + x as usize) * channels;
        [buf[i], buf[i + 1], buf[i + 2]]
    };
    let mut colours = std::collections::HashSet::new();
    let mut ink = 0usize;
    for y in 0..info.height {
        for x in 0..info.width {
            let p = px(x, y);
            colours.insert(p);
            // Neither the white canvases nor the page's light grey.
            if p.iter().any(|&c| c < 200) {
                ink += 1;
            }
        }
    }
    let total = (info.width * info.height) as usize;
    assert!(
        colours.len() > 50,
        "only {} distinct colours",
        colours.len()
    );
    assert!(ink * 100 > total, "only {ink} of {total} pixels drawn");
    // The bob (a filled circle of radius 7 in the run's colour, #1f77b4) at the tip.
    let (dom, _) = dump_dom(&browser, &u);
    let x = body_number(&dom, "data-view-x") + body_number(&dom, "data-tip-x");
    let y = body_number(&dom, "data-view-y") + body_number(&dom, "data-tip-y");
    let near = |c: [u8; 3]| {
        (c[0] as i32 - 31).abs() < 30
            && (c[1] as i32 - 119).abs() < 30
            && (c[2] as i32 - 180).abs() < 30
    };
    let mut bob = 0;
    for dy in -4i32..=4 {
        for dx in -4i32..=4 {
            let (px_x, px_y) = (x.round() as i32 + dx, y.round() as i32 + dy);
            if px_x >= 0
                && px_y >= 0
                && (px_x as u32) < info.width
                && (px_y as u32) < info.height
                && near(px(px_x as u32, px_y as u32))
            {
                bob += 1;
            }
        }
    }
    assert!(
        bob > 40,
        "the bob is not at ({x:.1}, {y:.1}): {bob} of 81 pixels in its colour"
    );
}

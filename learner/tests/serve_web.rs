//! The web page of `learner serve` in headless Chromium (Debian's `chromium`, installed by
//! `make setup`): it loads, lists a finished CLI run found on disk and a run training under the
//! service, and draws their learning curves, checked through the DOM (`--dump-dom`) and a
//! screenshot.
//!
//! The page keeps an EventSource open, and Chromium's virtual time does not advance while a
//! request is pending; the service is therefore configured to end each event stream after 1 s
//! (`sse_max_stream_s`), as it would for a buffering proxy, and the page reconnects.

mod serve_common;

use serde_json::json;
use serve_common::{Service, tiny_config};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

fn chromium() -> PathBuf {
    let find = || {
        ["chromium", "chromium-browser"].iter().find_map(|name| {
            std::env::var_os("PATH")?
                .to_str()?
                .split(':')
                .map(|d| Path::new(d).join(name))
                .find(|p| p.is_file())
        })
    };
    if let Some(p) = find() {
        return p;
    }
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } == 0 {
        let root = shared::workspace_root();
        let status = Command::new("make")
            .args(["-s", "-C"])
            .arg(root)
            .arg("setup-chromium")
            .status();
        if let (Ok(s), Some(p)) = (status, find())
            && s.success()
        {
            return p;
        }
    }
    panic!(
        "chromium is not installed and could not be installed here: run `make setup` (as root it installs Debian's chromium package)"
    );
}

fn headless(browser: &Path, args: &[&str], url: &str) -> std::process::Output {
    let profile = tempfile::tempdir().unwrap();
    let out = Command::new(browser)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--hide-scrollbars",
            "--virtual-time-budget=3000",
            &format!("--user-data-dir={}", profile.path().display()),
        ])
        .args(args)
        .arg(url)
        .output()
        .expect("running chromium");
    assert!(
        out.status.success(),
        "chromium {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The value of `name="..."` in the first tag of `html` that starts with `tag_start`.
fn attr(html: &str, tag_start: &str, name: &str) -> Option<String> {
    let i = html.find(tag_start)?;
    let tag = &html[i..i + html[i..].find('>')?];
    let key = format!(" {name}=\"");
    let j = tag.find(&key)? + key.len();
    Some(tag[j..j + tag[j..].find('"')?].to_owned())
}

#[test]
fn page_lists_the_run_and_draws_its_curve() {
    let browser = chromium();
    let dir = tempfile::tempdir().unwrap();
    // A finished run of the CLI, on disk before the service starts.
    let runs = Service::runs_dir(dir.path());
    let cfg = dir.path().join("tiny.toml");
    std::fs::write(&cfg, tiny_config(300, 6)).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["train", "--quiet", "--threads", "1", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(runs.join("web-run"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let svc = Service::start(dir.path(), "sse_max_stream_s = 1\n");
    let st = svc.json("/api/runs/web-run");
    assert_eq!(st["state"], "finished", "{st:#}");
    assert_eq!(st["origin"], "disk", "{st:#}");
    let episodes = st["episodes"].as_u64().unwrap();
    assert!(episodes >= 2, "{st:#}");
    // And a run of the service, training while the page loads.
    let body = json!({"id": "live-run", "config": tiny_config(1_000_000, 7)}).to_string();
    assert_eq!(svc.post("/api/runs", &body).status, 201);
    svc.wait_for(
        "/api/runs/live-run",
        Duration::from_secs(120),
        "a first episode",
        |v| v["episodes"].as_u64().unwrap_or(0) >= 1,
    );
    let url = format!("http://{}/", svc.addr);

    let dom = String::from_utf8(headless(&browser, &["--dump-dom"], &url).stdout).unwrap();
    let article = dom
        .find("<article class=\"run\" id=\"run-web-run\"")
        .map(|i| &dom[i..i + dom[i..].find("</article>").unwrap()])
        .unwrap_or_else(|| panic!("run not listed:\n{dom}"));
    assert_eq!(
        attr(article, "<article", "data-state").as_deref(),
        Some("finished")
    );
    assert_eq!(
        attr(article, "<article", "data-episodes"),
        Some(episodes.to_string()),
        "every episode is on the curve"
    );
    assert_eq!(
        attr(article, "<svg", "data-points"),
        Some(episodes.to_string())
    );
    for class in ["curve-return", "curve-success", "curve-collision"] {
        let points = attr(article, &format!("<polyline class=\"{class}\""), "points").unwrap();
        let pairs: Vec<(f64, f64)> = points
            .split_whitespace()
            .map(|p| {
                let (x, y) = p.split_once(',').unwrap();
                (x.parse().unwrap(), y.parse().unwrap())
            })
            .collect();
        assert_eq!(pairs.len() as u64, episodes, "{class}: {points}");
        assert!(
            pairs.windows(2).all(|w| w[1].0 > w[0].0),
            "x grows with the steps: {points}"
        );
        assert!(
            pairs
                .iter()
                .all(|&(x, y)| (0.0..=600.0).contains(&x) && (0.0..=200.0).contains(&y))
        );
    }
    let rate = st["success_rate"].as_f64().unwrap();
    let shown: f64 = attr(article, "<b class=\"success-rate\"", "data-value")
        .unwrap()
        .parse()
        .unwrap();
    assert!((shown - rate).abs() < 1e-9, "{shown} vs {rate}");
    let collisions = st["collision_pct"].as_f64().unwrap();
    let shown: f64 = attr(article, "<b class=\"collision-pct\"", "data-value")
        .unwrap()
        .parse()
        .unwrap();
    assert!((shown - collisions).abs() < 1e-9, "{shown} vs {collisions}");
    assert!(
        article.contains(&format!("{:.1}%", collisions)),
        "{article}"
    );
    assert_eq!(
        attr(&dom, "<main id=\"runs\"", "data-count").as_deref(),
        Some("2")
    );
    let live = dom
        .find("<article class=\"run\" id=\"run-live-run\"")
        .map(|i| &dom[i..i + dom[i..].find("</article>").unwrap()])
        .unwrap_or_else(|| panic!("live run not listed:\n{dom}"));
    assert_eq!(
        attr(live, "<article", "data-state").as_deref(),
        Some("running")
    );
    let drawn: u64 = attr(live, "<svg", "data-points").unwrap().parse().unwrap();
    assert!(drawn >= 1, "{live}");
    let points = attr(live, "<polyline class=\"curve-return\"", "points").unwrap();
    assert_eq!(points.split_whitespace().count() as u64, drawn, "{live}");
    // Nothing else competes for the CPU while the screenshot is taken.
    assert_eq!(svc.post("/api/runs/live-run/stop", "").status, 202);
    // The controller's status was fetched (none runs in this test).
    assert_eq!(
        attr(&dom, "<span id=\"controller\"", "data-status").as_deref(),
        Some("not running"),
        "{dom}"
    );

    let shot = dir.path().join("page.png");
    headless(
        &browser,
        &[&format!("--screenshot={}", shot.display())],
        &url,
    );
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&shot).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let bytes = &buf[..info.buffer_size()];
    let channels = info.color_type.samples();
    assert!(channels >= 3, "{:?}", info.color_type);
    let pixels: Vec<[u8; 3]> = bytes.chunks(channels).map(|p| [p[0], p[1], p[2]]).collect();
    assert!(
        info.width >= 400 && info.height >= 300,
        "{}x{}",
        info.width,
        info.height
    );
    let mut colours = std::collections::HashSet::new();
    for p in &pixels {
        colours.insert([p[0] >> 4, p[1] >> 4, p[2] >> 4]);
    }
    assert!(
        colours.len() >= 8,
        "a blank page has a handful of colours: {}",
        colours.len()
    );
    let near = |c: [u8; 3]| {
        pixels
            .iter()
            .filter(|p| (0..3).all(|i| (p[i] as i32 - c[i] as i32).abs() <= 40))
            .count()
    };
    // The header bar and the three curves: a curve across the chart is several hundred
    // pixels of its colour, the legend's swatch under a hundred.
    let counts = [
        near([0x22, 0x30, 0x3f]),
        near([0x1f, 0x6f, 0xeb]),
        near([0x1a, 0x9e, 0x4b]),
        near([0xd1, 0x36, 0x2f]),
    ];
    assert!(counts[0] > 5000, "header: {counts:?}");
    assert!(counts[1] > 300, "return curve: {counts:?}");
    assert!(counts[2] > 300, "success curve: {counts:?}");
    assert!(counts[3] > 250, "collision curve: {counts:?}");
    eprintln!("colour counts (header, return, success, collision): {counts:?}");
}

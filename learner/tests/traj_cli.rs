//! `learner traj fit | adapt | plot` end to end on synthetic demonstrations.

use learner::demos::{self, synthetic};
use std::process::Command;

fn learner(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(args)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

#[test]
fn fit_adapt_and_plot() {
    let dir = tempfile::tempdir().unwrap();
    let demo_dir = dir.path().join("demos");
    std::fs::create_dir(&demo_dir).unwrap();
    for d in synthetic::l_insertion_set(2, 1, &Default::default(), 50.0) {
        demos::save_quaternion_csv(&d, &demo_dir.join(format!("{}.csv", d.source))).unwrap();
    }
    let model = dir.path().join("profile.json");
    let s = |p: &std::path::Path| p.to_str().unwrap().to_owned();
    let (ok, text) = learner(&["traj", "fit", "--demos", &s(&demo_dir), "--out", &s(&model)]);
    assert!(ok, "{text}");
    assert!(text.contains("reproduction RMS"), "{text}");

    let csv = dir.path().join("adapted.csv");
    let (ok, text) = learner(&[
        "traj",
        "adapt",
        "--model",
        &s(&model),
        "--start",
        "0.32,0.006,0.095,3.1,0,0",
        "--goal",
        "0.37,0.0,0.05,3.14159265,0,0",
        "--coupling",
        "1,0,-1,0,0,0",
        "--omega",
        "0.5,0,0,0,0,0",
        "--out",
        &s(&csv),
    ]);
    assert!(ok, "{text}");
    let out = std::fs::read_to_string(&csv).unwrap();
    assert!(out.starts_with("demo,t,x,y,z,qx,qy,qz,qw\n"));
    let last: Vec<f64> = out
        .lines()
        .last()
        .unwrap()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    assert!(
        (last[2] - 0.37).abs() < 1e-4 && last[4].abs() < 0.0501,
        "{last:?}"
    );

    let (ok, text) = learner(&[
        "traj",
        "adapt",
        "--model",
        &s(&model),
        "--start",
        "1,2",
        "--goal",
        "0,0,0,0,0,0",
        "--out",
        &s(&csv),
    ]);
    assert!(!ok && text.contains("--start"), "{text}");
    let (ok, text) = learner(&[
        "traj",
        "adapt",
        "--model",
        &s(&model),
        "--start",
        "0,0,0,0,0,0",
        "--goal",
        "0,0,0,0,0,0",
        "--coupling",
        "2,0,0,0,0,0",
        "--out",
        &s(&csv),
    ]);
    assert!(
        !ok && text.contains("--coupling") && text.contains("outside [-1, 1]"),
        "{text}"
    );

    let png = dir.path().join("fig4.png");
    let (ok, text) = learner(&["traj", "plot", "--model", &s(&model), "--out", &s(&png)]);
    assert!(ok, "{text}");
    let bytes = std::fs::read(&png).unwrap();
    assert!(bytes.starts_with(b"\x89PNG") && bytes.len() > 10_000);
}

//! Demonstration files: both layouts parse, bad files are named by file, line and column.

use learner::demos::{self, synthetic};
use std::path::Path;

const RTDE_HEADER: &str = "timestamp,actual_TCP_pose_0,actual_TCP_pose_1,actual_TCP_pose_2,actual_TCP_pose_3,actual_TCP_pose_4,actual_TCP_pose_5";

fn rtde(rows: &[&str]) -> String {
    let mut s = format!("{RTDE_HEADER}\n");
    for r in rows {
        s.push_str(r);
        s.push('\n');
    }
    s
}

fn err(text: &str) -> String {
    demos::parse(text, Path::new("demo7.csv"))
        .unwrap_err()
        .to_string()
}

#[test]
fn both_layouts_load_the_same_trajectory() {
    let d = synthetic::l_insertion(3, &Default::default(), &synthetic::goal(), 50.0);
    let dir = tempfile::tempdir().unwrap();
    let q = dir.path().join("q.csv");
    demos::save_quaternion_csv(&d, &q).unwrap();
    let mut text = format!("{RTDE_HEADER},actual_TCP_force_0\n");
    for (t, p) in d.times.iter().zip(&d.poses) {
        let u = p.to_ur();
        text.push_str(&format!(
            "{t},{},{},{},{},{},{},0.5\n",
            u[0], u[1], u[2], u[3], u[4], u[5]
        ));
    }
    let r = dir.path().join("r.csv");
    std::fs::write(&r, text).unwrap();
    let all = demos::load_all(&[dir.path().to_owned()]).unwrap();
    assert_eq!(all.len(), 2);
    for got in &all {
        assert_eq!(got.len(), d.len());
        for (a, b) in got.poses.iter().zip(&d.poses) {
            assert!(a.distance(b) < 1e-12 && a.angle_to(b) < 1e-9);
        }
    }
    // UR's record.py writes spaces.
    let spaced = rtde(&["0 0.1 0.2 0.3 0 3.1 0", "0.002 0.1 0.2 0.29 0 3.1 0"]).replace(',', " ");
    assert_eq!(demos::parse(&spaced, Path::new("s.csv")).unwrap().len(), 2);
}

#[test]
fn nan_is_named_by_file_line_and_column() {
    let e = err(&rtde(&[
        "0,0.1,0.2,0.3,0,3.1,0",
        "0.002,0.1,NaN,0.3,0,3.1,0",
    ]));
    assert!(
        e.starts_with("demo7.csv:3: column `actual_TCP_pose_1`"),
        "{e}"
    );
    let e = err(&rtde(&[
        "0,0.1,0.2,0.3,0,3.1,0",
        "0.002,0.1,abc,0.3,0,3.1,0",
    ]));
    assert!(
        e.contains("demo7.csv:3") && e.contains("`abc` is not a number"),
        "{e}"
    );
}

#[test]
fn wrong_column_count_is_named_by_line() {
    let e = err(&rtde(&["0,0.1,0.2,0.3,0,3.1,0", "0.002,0.1,0.2,0.3,0,3.1"]));
    assert!(
        e.starts_with("demo7.csv:3:") && e.contains("6 columns, the header has 7"),
        "{e}"
    );
}

#[test]
fn non_increasing_timestamps_are_named() {
    let e = err(&rtde(&[
        "0,0.1,0.2,0.3,0,3.1,0",
        "0.002,0.1,0.2,0.3,0,3.1,0",
        "0.002,0.1,0.2,0.3,0,3.1,0",
    ]));
    assert!(
        e.starts_with("demo7.csv:4: column `timestamp`") && e.contains("does not increase"),
        "{e}"
    );
}

#[test]
fn empty_files_and_unknown_headers_are_errors() {
    assert!(err("").contains("demo7.csv: empty file"));
    assert!(err("# only a comment\n").contains("empty file"));
    assert!(err(&rtde(&[])).contains("demo7.csv:1: a header but no samples"));
    let e = err("a,b,c\n1,2,3\n");
    assert!(
        e.contains("demo7.csv:1") && e.contains("unknown header"),
        "{e}"
    );
    let e = err("x,y,z,qx,qy,qz\n1,2,3,0,0,0\n");
    assert!(e.contains("column `qw`") && e.contains("missing"), "{e}");
}

#[test]
fn non_unit_quaternion_is_rejected() {
    let e = err("t,x,y,z,qx,qy,qz,qw\n0,0,0,0,0,0,0,2\n");
    assert!(
        e.starts_with("demo7.csv:2: column `qw`") && e.contains("norm"),
        "{e}"
    );
}

#[test]
fn fewer_points_than_basis_functions_is_named_at_fit() {
    let mut rows = Vec::new();
    for i in 0..10 {
        rows.push(format!(
            "{},0.1,0.2,{},0,3.1,0",
            i as f64 * 0.01,
            0.3 - i as f64 * 0.001
        ));
    }
    let text = rtde(&rows.iter().map(String::as_str).collect::<Vec<_>>());
    let d = demos::parse(&text, Path::new("short.csv")).unwrap();
    let e = learner::dmp::Admp::fit(&[d], &Default::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("short.csv") && e.contains("10 samples") && e.contains("50 basis"),
        "{e}"
    );
}

#[test]
fn a_directory_without_csv_files_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let e = demos::load_all(&[dir.path().to_owned()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("no *.csv"), "{e}");
    let e = demos::load_all(&[dir.path().join("missing.csv")])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("missing.csv") && e.contains("cannot read"),
        "{e}"
    );
}

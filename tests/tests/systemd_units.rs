//! Every unit in `configs/systemd/` (controller-rt.service, and learner.service once it exists)
//! passes `systemd-analyze verify` with no output at all, warnings included. Verify checks that
//! ExecStart's program exists, so it runs on a copy whose `/usr/local/bin/<name>` points at the
//! freshly built binary of that name; everything else is the repository's text.

mod common;

use common::{UNIT_BINDIR, Unit, binary, describe, repo_units, systemd_verify};

/// The workspace's binaries the units may start.
const WORKSPACE_BINARIES: &[&str] = &["controller-rt", "learner", "sim", "ur-emulator"];

#[test]
fn every_unit_passes_systemd_analyze_verify_without_warnings() {
    let units = repo_units();
    let names: Vec<String> = units
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert!(
        names.iter().any(|n| n == "controller-rt.service"),
        "configs/systemd/ lacks controller-rt.service: {names:?}"
    );
    if !names.iter().any(|n| n == "learner.service") {
        eprintln!("note: configs/systemd/learner.service does not exist yet; checked {names:?}");
    }
    let dir = tempfile::tempdir().unwrap();
    for path in &units {
        let unit = Unit::load(path);
        let exec = unit.exec_start();
        let program = exec[0]
            .strip_prefix(UNIT_BINDIR)
            .unwrap_or_else(|| panic!("{}: ExecStart outside {UNIT_BINDIR}", path.display()));
        assert!(
            WORKSPACE_BINARIES.contains(&program),
            "{}: ExecStart runs `{program}`, not a binary of this workspace",
            path.display()
        );
        let built = binary(program);
        let copy = dir.path().join(path.file_name().unwrap());
        let text = unit.text.replace(
            &format!("{UNIT_BINDIR}{program}"),
            built.to_str().expect("UTF-8 target path"),
        );
        std::fs::write(&copy, text).unwrap();
        let out = systemd_verify(&copy);
        assert!(
            out.status.success() && out.stdout.is_empty() && out.stderr.is_empty(),
            "systemd-analyze verify {}: {}",
            path.display(),
            describe(&out)
        );
    }
}

/// The check above is worth something only if verify does complain about a broken unit: a
/// misspelt setting and a missing program must both produce output.
#[test]
fn systemd_analyze_verify_reports_a_broken_unit() {
    let unit = Unit::load(&common::repo().join("configs/systemd/controller-rt.service"));
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("controller-rt.service");
    let broken = unit
        .text
        .replace("LimitMEMLOCK=", "LimitMEMLOK=")
        .replace(UNIT_BINDIR, "/nonexistent/bin/");
    std::fs::write(&copy, broken).unwrap();
    let out = systemd_verify(&copy);
    let text =
        String::from_utf8_lossy(&out.stderr).into_owned() + &String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("LimitMEMLOK"), "{}", describe(&out));
    assert!(
        text.contains("/nonexistent/bin/controller-rt"),
        "{}",
        describe(&out)
    );
}

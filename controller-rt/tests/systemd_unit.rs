//! `configs/systemd/controller-rt.service` passes `systemd-analyze verify` without any output
//! (warnings included), and keeps the settings the daemon and iceoryx2 rely on. The unit's
//! ExecStart points at the installed binary; the test points it at the freshly built one, since
//! verify checks that the command exists.

use std::process::Command;

fn unit_text() -> String {
    let path = shared::workspace_root().join("configs/systemd/controller-rt.service");
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn unit_has_realtime_limits_and_no_iceoryx2_breaking_hardening() {
    let text = unit_text();
    let lines: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.starts_with('#'))
        .collect();
    for needed in [
        "Type=notify",
        "LimitMEMLOCK=infinity",
        "ReadWritePaths=/tmp/iceoryx2 /dev/shm",
    ] {
        assert!(lines.contains(&needed), "missing `{needed}`");
    }
    for prefix in ["WatchdogSec=", "LimitRTPRIO="] {
        assert!(
            lines.iter().any(|l| l.starts_with(prefix)),
            "missing {prefix}"
        );
    }
    for forbidden in [
        "PrivateTmp",
        "RemoveIPC",
        "DynamicUser",
        "RestrictRealtime",
        "PrivateIPC",
    ] {
        assert!(
            !lines.iter().any(|l| l.starts_with(forbidden)),
            "{forbidden} breaks iceoryx2 or SCHED_FIFO"
        );
    }
}

#[test]
fn unit_passes_systemd_analyze_verify_without_warnings() {
    if Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .is_err()
    {
        eprintln!("SKIPPED: systemd-analyze is not installed on this machine");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let unit = dir.path().join("controller-rt.service");
    let text = unit_text().replace(
        "/usr/local/bin/controller-rt",
        env!("CARGO_BIN_EXE_controller-rt"),
    );
    std::fs::write(&unit, text).unwrap();
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&unit)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stderr.trim().is_empty() && stdout.trim().is_empty(),
        "systemd-analyze verify: status {:?}\nstdout: {stdout}\nstderr: {stderr}",
        out.status
    );
}

//! `controller-rt` started the way `configs/systemd/controller-rt.service` starts it: the unit's
//! ExecStart arguments and WorkingDirectory with `/etc/adaptive-insertion` mapped to the
//! repository's `configs/` (so the shipped `controller.toml`, sim backend), a clean environment,
//! `NOTIFY_SOCKET` on a datagram socket this test listens on and `WATCHDOG_USEC` from the unit's
//! WatchdogSec. It must say READY=1, then ping WATCHDOG=1 well inside the watchdog period, and
//! stop cleanly (exit 0, STOPPING=1) on SIGTERM within the unit's TimeoutStopSec.
//!
//! The one addition to the unit's command line is `--instance`: a private iceoryx2 instance, so
//! the test never meets a deployed daemon or another test on the shipped `cell0`.

mod common;

use common::{NotifySocket, Reaped, UNIT_BINDIR, UNIT_SYSCONFDIR, Unit, binary, repo};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

/// Maps a path of the installed layout onto the repository (`/etc/adaptive-insertion/x` ->
/// `configs/x`); other words pass unchanged.
fn in_repo(word: &str) -> String {
    match word.strip_prefix(UNIT_SYSCONFDIR) {
        Some(rest) => format!("{}{rest}", repo().join("configs").display()),
        None => word.to_owned(),
    }
}

#[test]
fn controller_rt_as_its_unit_starts_it_says_ready_pings_the_watchdog_and_stops_on_sigterm() {
    let unit = Unit::load(&repo().join("configs/systemd/controller-rt.service"));
    assert_eq!(unit.get("Service", "Type"), Some("notify"));
    let exec = unit.exec_start();
    assert_eq!(exec[0], format!("{UNIT_BINDIR}controller-rt"));
    let args: Vec<String> = exec[1..].iter().map(|w| in_repo(w)).collect();
    let config = args
        .iter()
        .position(|a| a == "--config")
        .and_then(|i| args.get(i + 1))
        .expect("the unit passes --config");
    assert!(
        PathBuf::from(config).is_file(),
        "the unit's config {config} is not in the repository"
    );
    let workdir = in_repo(
        unit.get("Service", "WorkingDirectory")
            .expect("WorkingDirectory"),
    );
    let watchdog = unit.duration("WatchdogSec");
    let stop_timeout = unit.duration("TimeoutStopSec");
    let start_timeout = unit.duration("TimeoutStartSec");

    let notify = NotifySocket::bind();
    let home = tempfile::tempdir().unwrap();
    let log = tempfile::NamedTempFile::new().unwrap();
    let child = Command::new(binary("controller-rt"))
        .args(&args)
        .args(["--instance", &common::unique_instance("deploynotify")])
        .current_dir(&workdir)
        .env_clear()
        .env("PATH", "/usr/local/bin:/usr/bin:/bin")
        .env("HOME", home.path())
        .env("LANG", "C.UTF-8")
        .env("NOTIFY_SOCKET", &notify.path)
        .env("WATCHDOG_USEC", watchdog.as_micros().to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log.reopen().unwrap())
        .spawn()
        .expect("spawning controller-rt");
    let mut daemon = Reaped(child);
    let log_text = || std::fs::read_to_string(log.path()).unwrap_or_default();

    // READY=1 within the unit's start timeout, then three pings.
    let pings_wanted = 3;
    let seen = notify.collect_until(start_timeout + watchdog * 3, |seen| {
        let ready = seen.iter().position(|n| n.text == "READY=1");
        ready.is_some_and(|r| {
            seen[r..].iter().filter(|n| n.text == "WATCHDOG=1").count() >= pings_wanted
        })
    });
    let texts: Vec<&str> = seen.iter().map(|n| n.text.as_str()).collect();
    let ready = seen
        .iter()
        .position(|n| n.text == "READY=1")
        .unwrap_or_else(|| panic!("no READY=1; got {texts:?}\nstderr:\n{}", log_text()));
    assert!(
        !texts[..ready].contains(&"WATCHDOG=1"),
        "a watchdog ping before READY=1: {texts:?}"
    );
    assert_eq!(
        texts.iter().filter(|t| **t == "READY=1").count(),
        1,
        "{texts:?}"
    );
    let pings: Vec<_> = seen[ready..]
        .iter()
        .filter(|n| n.text == "WATCHDOG=1")
        .collect();
    assert!(
        pings.len() >= pings_wanted,
        "{} pings in {:?} after READY=1 (WatchdogSec {watchdog:?}): {texts:?}\nstderr:\n{}",
        pings.len(),
        start_timeout + watchdog * 3,
        log_text()
    );
    // systemd restarts the service when a ping is WatchdogSec late; the daemon aims at a third.
    let mut last = seen[ready].at;
    for p in &pings {
        let gap = p.at - last;
        assert!(
            gap < watchdog * 3 / 4,
            "{gap:?} between watchdog pings, WatchdogSec {watchdog:?}"
        );
        last = p.at;
    }

    let status = common::terminate(&mut daemon.0, stop_timeout);
    assert_eq!(
        status.code(),
        Some(0),
        "SIGTERM must stop controller-rt cleanly: {status}\nstderr:\n{}",
        log_text()
    );
    let rest = notify.collect_until(Duration::from_millis(300), |_| false);
    assert!(
        seen.iter().chain(&rest).any(|n| n.text == "STOPPING=1"),
        "no STOPPING=1 after SIGTERM: {:?}",
        rest.iter().map(|n| &n.text).collect::<Vec<_>>()
    );
}

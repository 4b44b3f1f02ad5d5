//! Helpers shared by the deployment tests: the workspace's paths and freshly built binaries, the
//! systemd unit files, and systemd's notify protocol on a datagram socket the test listens on.

#![allow(dead_code)] // each test binary uses a different part

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// Prefix of ExecStart in the repository's units (the default `make install` prefix).
pub const UNIT_BINDIR: &str = "/usr/local/bin/";
/// Config directory the repository's units name (the default `make install` SYSCONFDIR).
pub const UNIT_SYSCONFDIR: &str = "/etc/adaptive-insertion";

pub fn repo() -> PathBuf {
    shared::workspace_root()
}

/// The directory holding the workspace's binaries (`controller-rt`, `learner`, `sim`, ...),
/// built once per test process in this test's profile. `cargo test` only builds the binaries
/// of the package under test, and this crate has none, so the test builds them itself; when they
/// are fresh this is a no-op of a second or two.
pub fn binaries() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        // target/<profile>/deps/<test binary>
        let exe = std::env::current_exe().expect("own path");
        let profile_dir = exe
            .parent()
            .and_then(Path::parent)
            .expect("test binary under target/<profile>/deps")
            .to_path_buf();
        let target_dir = profile_dir.parent().expect("target dir").to_path_buf();
        let cargo = std::env::var_os("CARGO").unwrap_or_else(|| env!("CARGO").into());
        let mut cmd = Command::new(cargo);
        cmd.current_dir(repo())
            .args([
                "build",
                "-p",
                "controller-rt",
                "-p",
                "learner",
                "-p",
                "sim",
                "--bins",
            ])
            .env("CARGO_TARGET_DIR", &target_dir);
        if profile_dir.file_name().is_some_and(|n| n == "release") {
            cmd.arg("--release");
        }
        let out = cmd.output().expect("running cargo build");
        assert!(
            out.status.success(),
            "cargo build of the workspace binaries failed ({}):\n{}",
            out.status,
            tail(&out.stderr, 4000)
        );
        profile_dir
    })
}

pub fn binary(name: &str) -> PathBuf {
    let p = binaries().join(name);
    assert!(p.is_file(), "{} was not built", p.display());
    p
}

/// The last `max` bytes of a process's output, as text.
pub fn tail(bytes: &[u8], max: usize) -> String {
    let s = String::from_utf8_lossy(bytes);
    let start = s.len().saturating_sub(max);
    let start = (start..=s.len())
        .find(|i| s.is_char_boundary(*i))
        .unwrap_or(0);
    s[start..].to_owned()
}

pub fn describe(out: &Output) -> String {
    format!(
        "status {}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        tail(&out.stdout, 4000),
        tail(&out.stderr, 4000)
    )
}

/// The repository's units, `configs/systemd/*.service`, sorted by name.
pub fn repo_units() -> Vec<PathBuf> {
    let dir = repo().join("configs/systemd");
    let mut units: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("directory entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "service"))
        .collect();
    units.sort();
    units
}

/// A unit file's `Key=value` settings (comments and section headers dropped; a later setting of
/// the same key comes later in `all`).
pub struct Unit {
    pub path: PathBuf,
    pub text: String,
    settings: Vec<(String, String, String)>,
}

impl Unit {
    pub fn load(path: &Path) -> Unit {
        let text =
            std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let mut section = String::new();
        let mut settings = Vec::new();
        for line in text.lines().map(str::trim) {
            if line.is_empty() || line.starts_with('#') || line.starts_with(';') {
                continue;
            }
            if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                section = name.to_owned();
            } else if let Some((k, v)) = line.split_once('=') {
                settings.push((section.clone(), k.trim().to_owned(), v.trim().to_owned()));
            }
        }
        Unit {
            path: path.to_path_buf(),
            text,
            settings,
        }
    }

    pub fn get(&self, section: &str, key: &str) -> Option<&str> {
        self.settings
            .iter()
            .rev()
            .find(|(s, k, _)| s == section && k == key)
            .map(|(_, _, v)| v.as_str())
    }

    fn required(&self, key: &str) -> &str {
        self.get("Service", key)
            .unwrap_or_else(|| panic!("{}: no {key}= in [Service]", self.path.display()))
    }

    /// ExecStart split into words, without systemd's `-@+!` prefixes (the units quote nothing).
    pub fn exec_start(&self) -> Vec<String> {
        let line = self
            .required("ExecStart")
            .trim_start_matches(['-', '@', '+', '!', ':']);
        line.split_whitespace().map(str::to_owned).collect()
    }

    pub fn duration(&self, key: &str) -> Duration {
        let v = self.required(key);
        parse_timespan(v).unwrap_or_else(|| panic!("{}: {key}={v}", self.path.display()))
    }
}

/// systemd time spans as the units use them: `2s`, `500ms`, `1min`, `1min 30s`, a bare number of
/// seconds.
pub fn parse_timespan(text: &str) -> Option<Duration> {
    let mut total = 0.0;
    for word in text.split_whitespace() {
        let split = word
            .find(|c: char| !(c.is_ascii_digit() || c == '.'))
            .unwrap_or(word.len());
        let (num, unit) = word.split_at(split);
        let n: f64 = num.parse().ok()?;
        let scale = match unit {
            "" | "s" | "sec" => 1.0,
            "ms" | "msec" => 1e-3,
            "us" | "usec" => 1e-6,
            "m" | "min" => 60.0,
            "h" | "hr" => 3600.0,
            _ => return None,
        };
        total += n * scale;
    }
    Some(Duration::from_secs_f64(total))
}

/// `systemd-analyze verify` on one unit file; its combined output must be empty for a pass.
pub fn systemd_verify(unit: &Path) -> Output {
    let probe = Command::new("systemd-analyze").arg("--version").output();
    assert!(
        probe.is_ok_and(|o| o.status.success()),
        "systemd-analyze is not installed: run `make setup` (its setup-deploy-tools step installs \
         Debian's systemd package, which provides it)"
    );
    Command::new("systemd-analyze")
        .arg("verify")
        .arg(unit)
        .output()
        .expect("running systemd-analyze verify")
}

/// The listening end of `NOTIFY_SOCKET`: a unix datagram socket in a temp dir.
pub struct NotifySocket {
    pub path: PathBuf,
    sock: UnixDatagram,
    _dir: tempfile::TempDir,
}

/// One sd_notify datagram and when it arrived.
#[derive(Debug, Clone)]
pub struct Notification {
    pub text: String,
    pub at: Instant,
}

impl NotifySocket {
    pub fn bind() -> NotifySocket {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("notify.sock");
        let sock = UnixDatagram::bind(&path).expect("binding the notify socket");
        NotifySocket {
            path,
            sock,
            _dir: dir,
        }
    }

    /// The next datagram (a datagram may carry several newline-separated assignments: each is
    /// one notification), or None after `timeout`.
    pub fn recv(&self, timeout: Duration) -> Vec<Notification> {
        self.sock
            .set_read_timeout(Some(timeout.max(Duration::from_millis(1))))
            .expect("socket timeout");
        let mut buf = [0u8; 4096];
        match self.sock.recv(&mut buf) {
            Ok(n) => {
                let at = Instant::now();
                String::from_utf8_lossy(&buf[..n])
                    .lines()
                    .map(str::trim)
                    .filter(|l| !l.is_empty())
                    .map(|l| Notification {
                        text: l.to_owned(),
                        at,
                    })
                    .collect()
            }
            Err(_) => Vec::new(),
        }
    }

    /// Collects notifications until `done` holds for them or `timeout` passes.
    pub fn collect_until(
        &self,
        timeout: Duration,
        mut done: impl FnMut(&[Notification]) -> bool,
    ) -> Vec<Notification> {
        let start = Instant::now();
        let mut seen = Vec::new();
        while !done(&seen) {
            let left = timeout.saturating_sub(start.elapsed());
            if left.is_zero() {
                break;
            }
            seen.extend(self.recv(left));
        }
        seen
    }
}

/// Sends SIGTERM (what `systemctl stop` sends with the units' KillSignal) and waits for the exit.
pub fn terminate(child: &mut Child, timeout: Duration) -> ExitStatus {
    // SAFETY: kill(2) on the pid of a child this process spawned and has not reaped.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("waiting for the child") {
            return status;
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            panic!("no exit within {timeout:?} of SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Kills and reaps a child on drop, so a failed assertion leaves no daemon behind.
pub struct Reaped(pub Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// An iceoryx2 instance name no other test or deployed daemon uses.
pub fn unique_instance(tag: &str) -> String {
    format!("{tag}{}", std::process::id())
}

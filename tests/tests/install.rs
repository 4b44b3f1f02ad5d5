//! `make install DESTDIR=<tmp> PREFIX=...` (with `INSTALL_BUILD=0 INSTALL_FROM=<the binaries
//! this test built>`, so no release build and no `make setup` run inside the test) produces the
//! documented tree, and the tree works on its own:
//!
//! - every binary, config, unit and doc is where docs/deployment.md says, configs byte for byte;
//! - the installed units name the installed binaries and configs, and pass `systemd-analyze
//!   verify` against them;
//! - the installed learner finds its bundled libtorch through its rpath (`ldd`, and `learner
//!   doctor` with the build's venv hidden in a private mount namespace when root may do that);
//! - the installed controller-rt, started from the installed WorkingDirectory, loads a task that
//!   exists only in the installed config tree and says READY=1;
//! - a reinstall keeps an operator's edited config and puts the shipped one beside it (.dist),
//!   and updates a config the operator left alone;
//! - a prefix outside /usr is self-contained, with the units rewritten to it.

mod common;

use common::{NotifySocket, Reaped, Unit, binaries, describe, repo, systemd_verify};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::Mutex;
use std::time::Duration;

/// The two installs copy ~1 GB each (debug binaries and libtorch): one at a time.
static ONE_INSTALL_AT_A_TIME: Mutex<()> = Mutex::new(());

const BINARIES: &[&str] = &[
    "controller-rt",
    "learner",
    "sim",
    "sim-bench",
    "ur-emulator",
];

fn make_install(destdir: &Path, prefix: &str, extra: &[&str]) -> Output {
    let mut cmd = Command::new("make");
    cmd.current_dir(repo())
        .arg("--no-print-directory")
        .arg("install")
        .arg(format!("DESTDIR={}", destdir.display()))
        .arg(format!("PREFIX={prefix}"))
        .arg("INSTALL_BUILD=0")
        .arg(format!("INSTALL_FROM={}", binaries().display()))
        .args(extra)
        // A `make test` above us must not hand its jobserver or flags to this make.
        .env_remove("MAKEFLAGS")
        .env_remove("MFLAGS")
        .env_remove("MAKELEVEL");
    let out = cmd.output().expect("running make install");
    assert!(out.status.success(), "make install: {}", describe(&out));
    out
}

fn under(root: &Path, absolute: &str) -> PathBuf {
    root.join(absolute.trim_start_matches('/'))
}

fn is_executable(p: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(p).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
}

/// Repository files below `configs/` that `make install` ships (paths relative to `configs/`).
fn shipped_configs() -> Vec<PathBuf> {
    let configs = repo().join("configs");
    let mut files = Vec::new();
    for entry in std::fs::read_dir(&configs).unwrap() {
        let p = entry.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            files.push(p);
        }
    }
    for dir in ["tasks", "demos", "urscript", "experiments"] {
        let mut stack = vec![configs.join(dir)];
        while let Some(d) = stack.pop() {
            let Ok(rd) = std::fs::read_dir(&d) else {
                continue;
            };
            for e in rd {
                let p = e.unwrap().path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    files.push(p);
                }
            }
        }
    }
    files
        .into_iter()
        .map(|p| p.strip_prefix(&configs).unwrap().to_path_buf())
        .collect()
}

/// The installed unit's ExecStart program and absolute arguments exist in `root`, and verify
/// passes on a copy whose paths are prefixed with `root` (verify checks the program exists).
fn check_installed_unit(root: &Path, unit_path: &Path, bindir: &str, sysconfdir: &str) {
    let unit = Unit::load(unit_path);
    let exec = unit.exec_start();
    assert!(
        exec[0].starts_with(&format!("{bindir}/")),
        "{}: ExecStart {} is not in {bindir}",
        unit_path.display(),
        exec[0]
    );
    assert!(
        is_executable(&under(root, &exec[0])),
        "{} not installed",
        exec[0]
    );
    let configs: Vec<&String> = exec
        .iter()
        .skip(1)
        .filter(|w| w.starts_with(&format!("{sysconfdir}/")))
        .collect();
    assert!(
        !configs.is_empty(),
        "{}: ExecStart names no config in {sysconfdir}",
        unit_path.display()
    );
    for word in configs {
        assert!(
            under(root, word).exists(),
            "{word} (from {}) not installed",
            unit_path.display()
        );
    }
    // A WorkingDirectory in the config tree must be installed; one elsewhere (a StateDirectory
    // under /var/lib) is made by systemd at start.
    if let Some(wd) = unit.get("Service", "WorkingDirectory") {
        let wd = wd.trim_start_matches('-');
        if wd.starts_with(sysconfdir) {
            assert!(
                under(root, wd).is_dir(),
                "WorkingDirectory {wd} not installed"
            );
        }
    }
    let copy_dir = tempfile::tempdir().unwrap();
    let copy = copy_dir.path().join(unit_path.file_name().unwrap());
    let program = under(root, &exec[0]);
    std::fs::write(
        &copy,
        unit.text.replace(&exec[0], program.to_str().unwrap()),
    )
    .unwrap();
    let out = systemd_verify(&copy);
    assert!(
        out.status.success() && out.stdout.is_empty() && out.stderr.is_empty(),
        "systemd-analyze verify of the installed {}: {}",
        unit_path.display(),
        describe(&out)
    );
}

fn check_installed_learner(learner: &Path, libdir: &Path) {
    let ldd = Command::new("ldd")
        .arg(learner)
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&ldd.stdout).into_owned();
    for lib in ["libtorch_cpu.so", "libc10.so"] {
        let line = text
            .lines()
            .find(|l| l.trim_start().starts_with(lib))
            .unwrap_or_else(|| panic!("ldd {}: no {lib}\n{text}", learner.display()));
        let resolved = line
            .split("=>")
            .nth(1)
            .and_then(|r| r.split_whitespace().next());
        let resolved = resolved.map(|r| std::fs::canonicalize(r).unwrap());
        assert_eq!(
            resolved.as_deref().and_then(Path::parent),
            Some(std::fs::canonicalize(libdir).unwrap().as_path()),
            "{lib} must come from the installed tree: {line}"
        );
    }
    let doctor = |cmd: &mut Command| {
        let out = cmd.env_remove("LD_LIBRARY_PATH").output().unwrap();
        assert!(
            out.status.success()
                && String::from_utf8_lossy(&out.stdout).contains("one Adam step ok"),
            "installed learner doctor: {}",
            describe(&out)
        );
    };
    doctor(Command::new(learner).arg("doctor"));
    // The strongest check: the build's venv is not there at all. Needs root (mount namespace).
    let venv = std::env::var("VIRTUAL_ENV")
        .ok()
        .filter(|v| Path::new(v).is_dir());
    let root = unsafe { libc::geteuid() } == 0;
    let unshare = Command::new("unshare").args(["-m", "true"]).output();
    match (venv, root && unshare.is_ok_and(|o| o.status.success())) {
        (Some(venv), true) => {
            let empty = tempfile::tempdir().unwrap();
            let script = format!(
                "mount --bind '{}' '{venv}' && [ -z \"$(ls -A '{venv}')\" ] && exec '{}' doctor",
                empty.path().display(),
                learner.display()
            );
            doctor(Command::new("unshare").args(["-m", "sh", "-c", &script]));
        }
        _ => eprintln!("note: not root (or no unshare): learner doctor ran with the venv in place"),
    }
}

/// The installed controller-rt from the installed WorkingDirectory finds a task that only the
/// installed config tree has (through `configs/tasks` of its working directory).
fn check_installed_controller(root: &Path, unit_path: &Path) {
    let unit = Unit::load(unit_path);
    let exec = unit.exec_start();
    let workdir = under(root, unit.get("Service", "WorkingDirectory").unwrap());
    let tasks = workdir.join("configs/tasks");
    let probe = std::fs::read_to_string(tasks.join("l-a1.toml"))
        .unwrap()
        .replace("name = \"l-a1\"", "name = \"deploy-probe\"");
    std::fs::write(tasks.join("deploy-probe.toml"), probe).unwrap();
    let args: Vec<String> = exec[1..]
        .iter()
        .map(|w| {
            if w.starts_with('/') {
                under(root, w).display().to_string()
            } else {
                w.clone()
            }
        })
        .collect();
    let notify = NotifySocket::bind();
    let log = tempfile::NamedTempFile::new().unwrap();
    let child = Command::new(under(root, &exec[0]))
        .args(&args)
        .args([
            "--task",
            "deploy-probe",
            "--instance",
            &common::unique_instance("deployinst"),
        ])
        .current_dir(&workdir)
        .env_clear()
        .env("PATH", "/usr/bin:/bin")
        .env("NOTIFY_SOCKET", &notify.path)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log.reopen().unwrap())
        .spawn()
        .unwrap();
    let mut daemon = Reaped(child);
    let seen = notify.collect_until(Duration::from_secs(30), |s| {
        s.iter().any(|n| n.text == "READY=1")
    });
    assert!(
        seen.iter().any(|n| n.text == "READY=1"),
        "installed controller-rt did not get ready: {:?}\nstderr:\n{}",
        seen,
        std::fs::read_to_string(log.path()).unwrap_or_default()
    );
    let status = common::terminate(&mut daemon.0, Duration::from_secs(10));
    assert_eq!(status.code(), Some(0), "{status}");
}

#[test]
fn make_install_under_usr_local_gives_a_working_tree() {
    let _one = ONE_INSTALL_AT_A_TIME
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let dest = tempfile::tempdir().unwrap();
    let root = dest.path();
    make_install(root, "/usr/local", &[]);

    for b in BINARIES {
        assert!(
            is_executable(&root.join("usr/local/bin").join(b)),
            "bin/{b}"
        );
    }
    let libdir = root.join("usr/local/lib/adaptive-insertion");
    for lib in ["libtorch_cpu.so", "libc10.so"] {
        assert!(libdir.join(lib).is_file(), "lib/adaptive-insertion/{lib}");
    }
    let etc = root.join("etc/adaptive-insertion");
    let shipped = shipped_configs();
    for must in [
        "controller.toml",
        "learner.toml",
        "tasks/l-a1.toml",
        "urscript/insertion_servo.script",
    ] {
        assert!(
            shipped.iter().any(|p| p == Path::new(must)),
            "configs/{must} missing in the repo"
        );
    }
    for rel in &shipped {
        let installed = std::fs::read(etc.join(rel))
            .unwrap_or_else(|e| panic!("etc/adaptive-insertion/{}: {e}", rel.display()));
        assert_eq!(
            installed,
            std::fs::read(repo().join("configs").join(rel)).unwrap(),
            "{}",
            rel.display()
        );
    }
    assert!(
        !etc.join("systemd").exists(),
        "units belong in the unit dir, not the configs"
    );
    assert_eq!(
        std::fs::read_link(etc.join("configs")).unwrap(),
        Path::new(".")
    );
    let docs = root.join("usr/local/share/doc/adaptive-insertion");
    for doc in ["README.md", "controller.md", "deployment.md"] {
        assert!(
            docs.join(doc).is_file(),
            "share/doc/adaptive-insertion/{doc}"
        );
    }

    let unitdir = root.join("etc/systemd/system");
    for repo_unit in common::repo_units() {
        let installed = unitdir.join(repo_unit.file_name().unwrap());
        assert!(installed.is_file(), "{} not installed", installed.display());
        check_installed_unit(
            root,
            &installed,
            "/usr/local/bin",
            "/etc/adaptive-insertion",
        );
    }
    check_installed_learner(&root.join("usr/local/bin/learner"), &libdir);
    check_installed_controller(root, &unitdir.join("controller-rt.service"));

    // An operator's edit survives a reinstall; a file the operator left alone is updated when
    // the shipped version changes (simulated: the install and the copy kept as "shipped last
    // time" both hold an older text).
    let shipped = root.join("usr/local/share/adaptive-insertion/configs");
    assert_eq!(
        std::fs::read(shipped.join("controller.toml")).unwrap(),
        std::fs::read(repo().join("configs/controller.toml")).unwrap()
    );
    let older = "# an older shipped learner.toml\n";
    std::fs::write(etc.join("learner.toml"), older).unwrap();
    std::fs::write(shipped.join("learner.toml"), older).unwrap();
    let controller_toml = etc.join("controller.toml");
    let edited = std::fs::read_to_string(&controller_toml)
        .unwrap()
        .replace("host = \"127.0.0.1\"", "host = \"192.168.56.101\"");
    std::fs::write(&controller_toml, &edited).unwrap();
    let out = make_install(root, "/usr/local", &[]);
    assert_eq!(std::fs::read_to_string(&controller_toml).unwrap(), edited);
    assert_eq!(
        std::fs::read(etc.join("controller.toml.dist")).unwrap(),
        std::fs::read(repo().join("configs/controller.toml")).unwrap()
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("controller.toml.dist"));
    assert_eq!(
        std::fs::read(etc.join("learner.toml")).unwrap(),
        std::fs::read(repo().join("configs/learner.toml")).unwrap(),
        "an unedited config follows the shipped version"
    );
    assert!(
        !etc.join("learner.toml.dist").exists(),
        "unedited configs get no .dist"
    );
}

#[test]
fn make_install_under_another_prefix_is_self_contained() {
    let _one = ONE_INSTALL_AT_A_TIME
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let dest = tempfile::tempdir().unwrap();
    let root = dest.path();
    let prefix = "/opt/adaptive-insertion";
    make_install(root, prefix, &[]);
    assert!(!root.join("etc").exists(), "nothing outside the prefix");
    assert!(!root.join("usr").exists(), "nothing outside the prefix");
    let p = under(root, prefix);
    assert!(p.join("etc/adaptive-insertion/controller.toml").is_file());
    assert!(is_executable(&p.join("bin/learner")));
    let unitdir = p.join("lib/systemd/system");
    for repo_unit in common::repo_units() {
        let installed = unitdir.join(repo_unit.file_name().unwrap());
        let text = std::fs::read_to_string(&installed)
            .unwrap_or_else(|e| panic!("{}: {e}", installed.display()));
        for stale in [
            "/usr/local/",
            "=/etc/adaptive-insertion",
            " /etc/adaptive-insertion",
        ] {
            assert!(
                !text
                    .lines()
                    .filter(|l| !l.trim_start().starts_with('#'))
                    .any(|l| l.contains(stale)),
                "{}: `{stale}` left after rewriting to {prefix}",
                installed.display()
            );
        }
        check_installed_unit(
            root,
            &installed,
            &format!("{prefix}/bin"),
            &format!("{prefix}/etc/adaptive-insertion"),
        );
    }
    check_installed_learner(&p.join("bin/learner"), &p.join("lib/adaptive-insertion"));
}

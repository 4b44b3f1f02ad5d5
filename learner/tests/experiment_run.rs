//! `learner experiment` end to end through the built binary on `configs/experiments/smoke.toml`
//! (2 seeds x l-a2 x {admp, none}, 400 steps, tiny networks): a local run with two parallel
//! children, its run directories and report, skipping and resuming on later invocations,
//! `collect` on a copy of the runs, and the emitted Slurm script's array tasks (executed here
//! with bash, as Slurm would) giving the same report as the local run.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

const RUNS: [&str; 4] = [
    "l-a2-admp-s0",
    "l-a2-admp-s1",
    "l-a2-none-s0",
    "l-a2-none-s1",
];

fn workspace() -> PathBuf {
    shared::workspace_root().canonicalize().unwrap()
}

fn smoke_spec() -> String {
    workspace()
        .join("configs/experiments/smoke.toml")
        .display()
        .to_string()
}

/// Runs the learner binary from the workspace root, as a user would.
fn learner(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(args)
        .current_dir(workspace())
        .output()
        .expect("running the learner binary")
}

fn text(o: &Output) -> String {
    format!(
        "--- stdout\n{}\n--- stderr\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn ok(o: Output) -> Output {
    assert!(o.status.success(), "learner failed:\n{}", text(&o));
    o
}

/// The local smoke experiment, run once for the tests of this file.
struct Smoke {
    dir: PathBuf,
    stderr: String,
}

fn smoke() -> &'static Smoke {
    static SMOKE: OnceLock<Smoke> = OnceLock::new();
    SMOKE.get_or_init(|| {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("experiment-smoke-local");
        let _ = std::fs::remove_dir_all(&dir);
        let out = ok(learner(&[
            "experiment",
            "run",
            "--spec",
            &smoke_spec(),
            "--jobs",
            "2",
            "--out",
            dir.to_str().unwrap(),
        ]));
        Smoke {
            dir,
            stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        }
    })
}

/// A PNG signature, an IHDR with a non-zero size and an IEND chunk at the end.
fn assert_png(path: &Path) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(bytes.len() > 1000, "{} is too small", path.display());
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", path.display());
    assert_eq!(&bytes[12..16], b"IHDR", "{}", path.display());
    let width = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let height = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    assert!(
        width >= 600 && height >= 400,
        "{}: {width}x{height}",
        path.display()
    );
    assert_eq!(&bytes[bytes.len() - 8..bytes.len() - 4], b"IEND");
}

/// The cells of the Markdown table rows that start with `prefix`.
fn rows<'a>(md: &'a str, prefix: &str) -> Vec<Vec<&'a str>> {
    md.lines()
        .filter(|l| l.starts_with(prefix))
        .map(|l| l.split('|').map(str::trim).collect())
        .collect()
}

/// Outcomes and 20-episode success rates of a run's `episodes.csv`.
fn episodes(run: &Path) -> Vec<(String, f64)> {
    let mut reader = csv::Reader::from_path(run.join("episodes.csv")).unwrap();
    reader
        .records()
        .map(|r| {
            let r = r.unwrap();
            (r[3].to_owned(), r[7].parse().unwrap())
        })
        .collect()
}

/// Sizes and modification times of the files a skipped run must leave alone.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, (u64, std::time::SystemTime)> {
    let mut m = BTreeMap::new();
    for run in RUNS {
        for f in [
            "train.log",
            "episodes.csv",
            "eval.json",
            "summary.json",
            "eval.log",
        ] {
            let p = dir.join(run).join(f);
            let meta = std::fs::metadata(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            m.insert(p, (meta.len(), meta.modified().unwrap()));
        }
    }
    m
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn local_run_writes_runs_and_report_then_skips_and_resumes() {
    let smoke = smoke();
    let dir = &smoke.dir;
    assert!(smoke.stderr.contains("4 runs"), "{}", smoke.stderr);
    assert!(smoke.stderr.contains("[4/4]"), "progress: {}", smoke.stderr);
    assert!(smoke.stderr.contains("[eval 4/4]"), "{}", smoke.stderr);

    // Run directories: the generated config, the training outputs, the logs, the evaluation.
    for name in RUNS {
        let run = dir.join(name);
        for f in [
            "run-config.toml",
            "run-controller.toml",
            "config.toml",
            "episodes.csv",
            "summary.json",
            "train.log",
            "eval.json",
            "eval.md",
            "learning_curve.png",
        ] {
            assert!(run.join(f).is_file(), "{name}/{f} missing");
        }
        let cfg: toml::Table = read(&run.join("run-config.toml")).parse().unwrap();
        let (method, seed) = (name.split('-').nth(2).unwrap(), &name[name.len() - 1..]);
        assert_eq!(cfg["task"].as_str(), Some("l-a2"));
        assert_eq!(cfg["method"].as_str(), Some(method));
        assert_eq!(cfg["seed"].as_integer().unwrap().to_string(), seed);
        assert_eq!(cfg["total_steps"].as_integer(), Some(400));
        assert_eq!(cfg["demonstrations"].as_integer(), Some(2));
        assert_eq!(cfg["sac"]["hidden"].as_array().unwrap().len(), 2);
        let summary: serde_json::Value =
            serde_json::from_str(&read(&run.join("summary.json"))).unwrap();
        assert_eq!(summary["steps"], 400);
        let log = read(&run.join("train.log"));
        assert!(
            log.contains("--threads 1") && log.contains("--quiet"),
            "{log}"
        );
        assert!(log.contains("learning l-a2 "), "{log}");
    }

    // The report: figures, and tables whose numbers are those of the run directories.
    let report = dir.join("report");
    assert_png(&report.join("success.png"));
    assert_png(&report.join("collisions.png"));
    let md = read(&report.join("report.md"));
    assert!(md.contains("Runs: 4 of 4 finished"), "{md}");
    assert!(
        md.contains("![Smoke: success rate on l-a2](success.png)"),
        "{md}"
    );
    assert!(md.contains("(collisions.png)"), "{md}");
    for method in ["admp", "none"] {
        let runs: Vec<Vec<(String, f64)>> = ["s0", "s1"]
            .iter()
            .map(|s| episodes(&dir.join(format!("l-a2-{method}-{s}"))))
            .collect();
        let collision_pct: Vec<f64> = runs
            .iter()
            .map(|eps| {
                100.0 * eps.iter().filter(|(o, _)| o == "collision").count() as f64
                    / eps.len() as f64
            })
            .collect();
        let mean = (collision_pct[0] + collision_pct[1]) / 2.0;
        let prefix = format!("| l-a2 | {method} | - | 2 |");
        let table_rows = rows(&md, &prefix);
        // One row in the collision table (7 columns), one in the converge table (8).
        let collision_rows: Vec<_> = table_rows.iter().filter(|r| r.len() == 9).collect();
        let converge_rows: Vec<_> = table_rows.iter().filter(|r| r.len() == 10).collect();
        assert_eq!((collision_rows.len(), converge_rows.len()), (1, 1), "{md}");
        assert_eq!(collision_rows[0][5], format!("{mean:.1}"), "{md}");
        // The CSV's rate covers the last 20 episodes once there are 20.
        let converged = runs
            .iter()
            .filter(|eps| eps.iter().skip(19).any(|(_, rate)| *rate >= 0.9))
            .count();
        let converge_row = converge_rows[0];
        assert_eq!(converge_row[5], format!("{converged}/2"), "{md}");
        if converged == 0 {
            assert_eq!(converge_row[6], "not converged within 400", "{md}");
        }

        // Table 1: 4 start-pose groups, the success rate the mean of the two evaluations.
        let t1 = rows(&md, &format!("| l-a2 | {method} | - | "));
        let t1: Vec<_> = t1.iter().filter(|r| r.len() == 11).collect();
        assert_eq!(t1.len(), 4, "{md}");
        assert_eq!(t1[0][5], "25-30", "{md}");
        assert_eq!(t1[3][6], "20-30", "{md}");
        for (g, row) in t1.iter().enumerate() {
            let rates: Vec<f64> = ["s0", "s1"]
                .iter()
                .map(|s| {
                    let e: serde_json::Value = serde_json::from_str(&read(
                        &dir.join(format!("l-a2-{method}-{s}/eval.json")),
                    ))
                    .unwrap();
                    let group = &e["groups"][g];
                    group["successes"].as_f64().unwrap() / group["trials"].as_f64().unwrap()
                })
                .collect();
            assert_eq!(row[7], "2", "{md}");
            assert!(
                row[8].starts_with(&format!("{:.2} (", (rates[0] + rates[1]) / 2.0)),
                "{md}"
            );
        }
    }
    let runs_csv = read(&report.join("runs.csv"));
    assert_eq!(runs_csv.lines().count(), 5, "{runs_csv}");

    // `collect` on a copy of the finished runs (no report, no spec copy) writes the same report.
    let copy = tempfile::tempdir().unwrap();
    for name in RUNS {
        copy_dir(&dir.join(name), &copy.path().join(name));
    }
    ok(learner(&[
        "experiment",
        "collect",
        "--spec",
        &smoke_spec(),
        "--dir",
        copy.path().to_str().unwrap(),
    ]));
    assert_eq!(read(&copy.path().join("report/report.md")), md);
    assert_eq!(read(&copy.path().join("report/runs.csv")), runs_csv);

    // A second invocation skips every finished run and touches none of their files.
    let before = snapshot(dir);
    let again = ok(learner(&[
        "experiment",
        "run",
        "--spec",
        &smoke_spec(),
        "--jobs",
        "2",
        "--out",
        dir.to_str().unwrap(),
    ]));
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(
        stderr.contains("4 finished (skipped), 0 to resume, 0 new"),
        "{stderr}"
    );
    assert!(
        !stderr.contains("[eval"),
        "evaluations are not repeated: {stderr}"
    );
    assert_eq!(snapshot(dir), before);
    assert_eq!(read(&report.join("report.md")), md);

    // An unfinished run (here: its summary is gone, its checkpoint is there) is resumed.
    let resumed = dir.join("l-a2-none-s1");
    std::fs::remove_file(resumed.join("summary.json")).unwrap();
    let third = ok(learner(&[
        "experiment",
        "run",
        "--spec",
        &smoke_spec(),
        "--out",
        dir.to_str().unwrap(),
    ]));
    let stderr = String::from_utf8_lossy(&third.stderr);
    assert!(
        stderr.contains("3 finished (skipped), 1 to resume"),
        "{stderr}"
    );
    let log = read(&resumed.join("train.log"));
    assert!(
        log.contains("--resume") && log.contains("resumed from"),
        "{log}"
    );
    assert!(resumed.join("summary.json").is_file());
    assert_eq!(
        read(&report.join("report.md")),
        md,
        "same data, same report"
    );
}

#[test]
fn slurm_array_tasks_reproduce_the_local_report() {
    let tmp = tempfile::tempdir().unwrap();
    let script = tmp.path().join("smoke.sbatch");
    let shared = tmp.path().join("shared");
    ok(learner(&[
        "experiment",
        "emit",
        "--spec",
        &smoke_spec(),
        "--format",
        "slurm",
        "--out",
        script.to_str().unwrap(),
        "--run-dir",
        shared.to_str().unwrap(),
    ]));
    // Each array task as Slurm would start it: the same script, its own SLURM_ARRAY_TASK_ID.
    for index in 0..RUNS.len() {
        let out = Command::new("bash")
            .arg(&script)
            .env("SLURM_ARRAY_TASK_ID", index.to_string())
            .env("SLURM_SUBMIT_DIR", workspace())
            .env("LEARNER", env!("CARGO_BIN_EXE_learner"))
            .output()
            .unwrap();
        assert!(out.status.success(), "array task {index}:\n{}", text(&out));
    }
    for name in RUNS {
        assert!(shared.join(name).join("eval.json").is_file(), "{name}");
    }
    ok(learner(&[
        "experiment",
        "collect",
        "--spec",
        &smoke_spec(),
        "--dir",
        shared.to_str().unwrap(),
    ]));
    let local = smoke().dir.join("report");
    for name in RUNS {
        assert_eq!(
            read(&shared.join(name).join("run-config.toml")),
            read(&smoke().dir.join(name).join("run-config.toml")),
            "{name}: the cluster job trains the config the local run trained"
        );
    }
    assert_eq!(
        read(&shared.join("report/report.md")),
        read(&local.join("report.md"))
    );
    assert_eq!(
        read(&shared.join("report/runs.csv")),
        read(&local.join("runs.csv"))
    );
    // An index outside the table is refused.
    let out = Command::new("bash")
        .arg(&script)
        .env("SLURM_ARRAY_TASK_ID", "4")
        .env("SLURM_SUBMIT_DIR", workspace())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
}

#[test]
fn a_failing_run_is_reported_and_the_others_finish() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = tmp.path().join("failing.toml");
    // `admp` adapts the base task's demonstrations: a base task that does not exist makes that
    // run fail when it starts, while `none` does not use it.
    std::fs::write(
        &spec,
        r#"
seeds = [0]
total_steps = 150
[overrides]
base_task = "no-such-task"
checkpoint_every = 0
sac = { hidden = [16, 16], batch_size = 16, learning_starts = 50, buffer_capacity = 1000, cuda = false }
[[runs]]
tasks = ["l-a2"]
methods = ["admp", "none"]
[report]
tables = ["collision"]
"#,
    )
    .unwrap();
    let out_dir = tmp.path().join("runs");
    let out = experiment_run(&spec, &out_dir);
    let all = text(&out);
    assert!(!out.status.success(), "{all}");
    assert!(all.contains("1 of 2 runs failed"), "{all}");
    assert!(all.contains("l-a2-admp-s0 FAILED"), "{all}");
    assert!(
        all.contains("no-such-task"),
        "the log's tail is shown: {all}"
    );
    assert!(out_dir.join("l-a2-none-s0/summary.json").is_file());
    let md = read(&out_dir.join("report/report.md"));
    assert!(md.contains("Runs: 1 of 2 finished"), "{md}");
    assert!(md.contains("- `l-a2-admp-s0`: not finished"), "{md}");
    assert_eq!(rows(&md, "| l-a2 | none | - | 1 |").len(), 1, "{md}");
}

/// A spec of one seed and `total_steps` steps with tiny networks, followed by `rest`.
fn tiny_spec(total_steps: u64, rest: &str) -> String {
    format!(
        r#"
seeds = [0]
total_steps = {total_steps}
[overrides]
checkpoint_every = 0
sac = {{ hidden = [16, 16], batch_size = 16, learning_starts = 50, buffer_capacity = 1000, cuda = false }}
{rest}"#
    )
}

/// `learner experiment run --jobs 2` of `spec` into `out_dir`.
fn experiment_run(spec: &Path, out_dir: &Path) -> Output {
    learner(&[
        "experiment",
        "run",
        "--spec",
        spec.to_str().unwrap(),
        "--jobs",
        "2",
        "--out",
        out_dir.to_str().unwrap(),
    ])
}

/// `[eval] policy = "validation"` evaluates each run with the policy its own checks ran: a block
/// validated stochastically is evaluated stochastically, the other block deterministically, and
/// a second `experiment run` finds both evaluations current.
#[test]
fn each_run_is_evaluated_as_its_validation_checks_ran() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = tmp.path().join("own-policy.toml");
    std::fs::write(
        &spec,
        tiny_spec(
            150,
            r#"
[[runs]]
tasks = ["l-a2"]
methods = ["none"]
[[runs]]
tasks = ["l-a2"]
methods = ["none"]
variant = "stochastic"
overrides = { validation.policy = "stochastic" }
[eval]
episodes_per_group = 1
policy = "validation"
[report]
tables = ["table1"]
"#,
        ),
    )
    .unwrap();
    let out_dir = tmp.path().join("runs");
    let run = || ok(experiment_run(&spec, &out_dir));
    run();
    let policy_of = |name: &str| {
        let json: serde_json::Value =
            serde_json::from_str(&read(&out_dir.join(name).join("eval.json"))).unwrap();
        json["policy"].as_str().unwrap().to_owned()
    };
    assert_eq!(policy_of("l-a2-none-s0"), "deterministic");
    assert_eq!(policy_of("l-a2-none-stochastic-s0"), "stochastic");
    let md = read(&out_dir.join("report/report.md"));
    assert!(
        md.contains("each run's validation policy") && !md.contains("--policy"),
        "{md}"
    );
    let again = run();
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(
        !stderr.contains("Table 1: evaluating"),
        "both evaluations are current: {stderr}"
    );
}

#[test]
fn bad_specs_name_file_line_and_field_and_dry_run_writes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = tmp.path().join("bad.toml");
    std::fs::write(
        &spec,
        "seeds = [0]\n[[runs]]\ntasks = [\"l-a2\"]\nmethods = [\"admp\", \"nope\"]\n",
    )
    .unwrap();
    let out = learner(&["experiment", "run", "--spec", spec.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml:4:") && err.contains("nope"), "{err}");

    std::fs::write(
        &spec,
        "seeds = [0]\n[overrides]\nsac.hiden = [4]\n[[runs]]\ntasks = [\"l-a2\"]\nmethods = [\"none\"]\n",
    )
    .unwrap();
    let out = learner(&["experiment", "run", "--spec", spec.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("bad.toml:") && err.contains("field `overrides`"),
        "{err}"
    );
    assert!(err.contains("hiden"), "{err}");

    let out_dir = tmp.path().join("never");
    let dry = ok(learner(&[
        "experiment",
        "run",
        "--spec",
        &smoke_spec(),
        "--out",
        out_dir.to_str().unwrap(),
        "--dry-run",
    ]));
    let stdout = String::from_utf8_lossy(&dry.stdout);
    for name in RUNS {
        assert!(stdout.contains(&format!("new      {name}: ")), "{stdout}");
    }
    assert!(stdout.contains("train --config"), "{stdout}");
    assert!(!out_dir.exists(), "a dry run writes nothing");
}

#[test]
fn one_experiment_at_a_time_per_directory_and_sigterm_checkpoints() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = tmp.path().join("long.toml");
    std::fs::write(
        &spec,
        tiny_spec(
            100_000,
            "[[runs]]\ntasks = [\"l-a2\"]\nmethods = [\"none\"]\n",
        ),
    )
    .unwrap();
    let out_dir = tmp.path().join("runs");
    let args = [
        "experiment",
        "run",
        "--spec",
        spec.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
    ];
    let first = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(args)
        .current_dir(workspace())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let csv = out_dir.join("l-a2-none-s0/episodes.csv");
    let started = std::time::Instant::now();
    while std::fs::read_to_string(&csv).map_or(0, |t| t.lines().count()) < 3 {
        assert!(started.elapsed().as_secs() < 60, "the run did not start");
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let second = learner(&args);
    assert!(!second.status.success());
    assert!(
        String::from_utf8_lossy(&second.stderr).contains("another `learner experiment run`"),
        "{}",
        text(&second)
    );
    // SIGTERM to the experiment: its child checkpoints, and the experiment says how to resume.
    // SAFETY: kill(2) on the child this test started and has not reaped.
    unsafe {
        libc::kill(first.id() as libc::pid_t, libc::SIGTERM);
    }
    let out = first.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("interrupted, checkpointed"), "{stderr}");
    assert!(stderr.contains("Run the same command again"), "{stderr}");
    let checkpoints = std::fs::read_dir(out_dir.join("l-a2-none-s0/checkpoints"))
        .unwrap()
        .count();
    assert_eq!(checkpoints, 1, "one checkpoint written on the signal");
}

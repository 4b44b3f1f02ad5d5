//! `learner experiment emit` through the built binary: the Slurm array script is valid bash with
//! one array task per run, and the Kubernetes manifest is valid YAML: a ConfigMap with every
//! run's config and an Indexed Job with one completion per run. (The Slurm script's tasks are
//! executed in `experiment_run.rs`.)

use std::path::PathBuf;
use std::process::Command;

fn workspace() -> PathBuf {
    shared::workspace_root().canonicalize().unwrap()
}

fn spec(name: &str) -> String {
    workspace()
        .join("configs/experiments")
        .join(name)
        .display()
        .to_string()
}

fn emit(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["experiment", "emit"])
        .args(args)
        .current_dir(workspace())
        .output()
        .expect("running the learner binary");
    assert!(
        out.status.success(),
        "emit {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn bash_syntax_ok(script: &str) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("script.sh");
    std::fs::write(&path, script).unwrap();
    let out = Command::new("bash").arg("-n").arg(&path).output().unwrap();
    assert!(
        out.status.success(),
        "bash -n: {}\n{script}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The run names of a dry run, in plan order.
fn planned_runs(spec: &str) -> Vec<String> {
    let out = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["experiment", "run", "--dry-run", "--spec", spec])
        .current_dir(workspace())
        .output()
        .unwrap();
    assert!(out.status.success());
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .skip(1)
        .filter_map(|l| l.split_whitespace().nth(1))
        .map(|n| n.trim_end_matches(':').to_owned())
        .collect()
}

#[test]
fn slurm_scripts_pass_bash_n_with_one_array_task_per_run() {
    for (name, n) in [
        ("smoke.toml", 4),
        ("fig6.toml", 15),
        ("fig6-30k.toml", 15),
        ("fig6-bound.toml", 15),
        ("fig7.toml", 30),
        ("ablations.toml", 24),
        ("ablations-15k.toml", 24),
        ("ablations-20k.toml", 24),
        ("table1.toml", 25),
    ] {
        let script = emit(&["--spec", &spec(name), "--format", "slurm"]);
        bash_syntax_ok(&script);
        assert!(
            script.contains(&format!("#SBATCH --array=0-{}\n", n - 1)),
            "{name}:\n{script}"
        );
        assert!(script.contains("#SBATCH --cpus-per-task=2\n"), "{name}");
        assert!(script.contains("#SBATCH --time="), "{name}");
        // The index table maps task i to run i of the plan.
        let runs = planned_runs(&spec(name));
        assert_eq!(runs.len(), n, "{name}");
        for (i, run) in runs.iter().enumerate() {
            assert!(
                script.contains(&format!("  {run}  # {i}\n")),
                "{name}: {run}"
            );
            assert!(script.contains(&format!("    {run})\n")), "{name}: {run}");
        }
        assert!(
            script.contains("\"$LEARNER\" train --config \"$OUT/run-config.toml\""),
            "{name}"
        );
        assert_eq!(
            script.contains("\"$LEARNER\" eval --run \"$OUT\""),
            name == "table1.toml" || name == "smoke.toml",
            "{name}: evaluation only for specs with Table 1"
        );
    }
    let custom = emit(&[
        "--spec",
        &spec("smoke.toml"),
        "--format",
        "slurm",
        "--run-dir",
        "/shared/x y",
        "--time",
        "01:30:00",
    ]);
    bash_syntax_ok(&custom);
    assert!(
        custom.contains("RUN_DIR=\"${RUN_DIR:-/shared/x y}\""),
        "{custom}"
    );
    assert!(custom.contains("#SBATCH --time=01:30:00"), "{custom}");
}

#[test]
fn k8s_manifest_is_an_indexed_job_with_one_completion_per_run() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("smoke.yaml");
    emit(&[
        "--spec",
        &spec("smoke.toml"),
        "--format",
        "k8s",
        "--image",
        "registry.example/learner:1.2",
        "--run-dir",
        "/mnt/runs",
        "--out",
        file.to_str().unwrap(),
    ]);
    let text = std::fs::read_to_string(&file).unwrap();
    let docs: Vec<serde_norway::Value> = serde_norway::Deserializer::from_str(&text)
        .map(|d| serde::Deserialize::deserialize(d).expect("valid YAML"))
        .collect();
    assert_eq!(docs.len(), 2, "{text}");
    let config_map = docs
        .iter()
        .find(|d| d["kind"] == "ConfigMap")
        .expect("a ConfigMap");
    let job = docs.iter().find(|d| d["kind"] == "Job").expect("a Job");
    assert_eq!(job["apiVersion"], "batch/v1");
    let spec_ = &job["spec"];
    assert_eq!(spec_["completionMode"], "Indexed");
    assert_eq!(spec_["completions"].as_u64(), Some(4));
    assert_eq!(
        spec_["parallelism"].as_u64(),
        Some(4),
        "smoke.toml's cluster.parallelism"
    );
    let pod = &spec_["template"]["spec"];
    assert_eq!(pod["restartPolicy"], "Never");
    assert_eq!(pod["activeDeadlineSeconds"].as_u64(), Some(600));
    let container = &pod["containers"][0];
    assert_eq!(container["image"], "registry.example/learner:1.2");
    let script = container["args"][0].as_str().unwrap();
    assert!(script.contains("JOB_COMPLETION_INDEX"), "{script}");
    assert!(
        script.contains("learner train --config \"$OUT/run-config.toml\""),
        "{script}"
    );
    bash_syntax_ok(script);
    assert_eq!(container["volumeMounts"][0]["mountPath"], "/mnt/runs");
    assert_eq!(
        pod["volumes"][0]["persistentVolumeClaim"]["claimName"],
        "smoke-runs"
    );
    assert_eq!(
        pod["volumes"][1]["configMap"]["name"],
        config_map["metadata"]["name"]
    );

    // The ConfigMap: the index table and every run's config, as the local run would write it.
    let data = &config_map["data"];
    let runs: Vec<&str> = data["runs.txt"].as_str().unwrap().lines().collect();
    assert_eq!(runs, planned_runs(&spec("smoke.toml")));
    for run in &runs {
        let cfg: toml::Table = data[format!("{run}.toml").as_str()]
            .as_str()
            .unwrap_or_else(|| panic!("no config for {run}"))
            .parse()
            .unwrap();
        let seed = cfg["seed"].as_integer().unwrap();
        let method = cfg["method"].as_str().unwrap();
        assert_eq!(*run, format!("l-a2-{method}-s{seed}"));
        assert_eq!(cfg["total_steps"].as_integer(), Some(400));
    }
    let controller: toml::Table = data["run-controller.toml"]
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!(!controller.is_empty());

    // A relative mount path is refused with a message.
    let out = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["experiment", "emit", "--format", "k8s", "--run-dir", "runs"])
        .args(["--spec", &spec("smoke.toml")])
        .current_dir(workspace())
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("absolute"));
}

//! `GET /metrics`: the Prometheus text exposition format (version 0.0.4).

use super::runs::{JobKind, Run, RunState};
use std::collections::BTreeMap;
use std::fmt::Write;

/// A label value with `\`, `"` and newlines escaped.
fn label(v: &str) -> String {
    v.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

fn family(out: &mut String, name: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} gauge");
}

pub fn render(runs: &BTreeMap<String, Run>) -> String {
    let mut out = String::new();
    family(
        &mut out,
        "learner_runs",
        "Runs and evaluations known to the service, by state.",
    );
    for state in RunState::ALL {
        let n = runs.values().filter(|r| r.state == state).count();
        let _ = writeln!(out, "learner_runs{{state=\"{}\"}} {n}", state.name());
    }
    let train: Vec<&Run> = runs.values().filter(|r| r.kind == JobKind::Train).collect();
    let labels = |r: &Run| {
        format!(
            "run=\"{}\",task=\"{}\",method=\"{}\"",
            label(&r.id),
            label(r.task.as_deref().unwrap_or("")),
            label(r.method.as_deref().unwrap_or(""))
        )
    };
    type Metric = fn(&Run) -> Option<f64>;
    let per_run: [(&str, &str, Metric); 6] = [
        ("learner_run_steps", "Environment steps done.", |r| {
            Some(r.steps() as f64)
        }),
        ("learner_run_episodes", "Training episodes finished.", |r| {
            Some(r.episodes() as f64)
        }),
        (
            "learner_run_success_rate",
            "Success rate over the last 20 episodes (0-1).",
            Run::success_rate,
        ),
        (
            "learner_run_collision_percent",
            "Episodes ended by excessive force, percent of all.",
            Run::collision_pct,
        ),
        (
            "learner_run_steps_per_second",
            "Training speed, environment steps per second.",
            Run::steps_per_second,
        ),
        ("learner_run_running", "1 while the run is training.", |r| {
            Some(f64::from(u8::from(r.state == RunState::Running)))
        }),
    ];
    for (name, help, value) in per_run {
        family(&mut out, name, help);
        for r in &train {
            if let Some(v) = value(r).filter(|v| v.is_finite()) {
                let _ = writeln!(out, "{name}{{{}}} {v}", labels(r));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::super::runs::Origin;
    use super::*;

    #[test]
    fn every_state_is_counted_and_labels_are_escaped() {
        let mut runs = BTreeMap::new();
        let mut r = Run::new(
            "a\"b".into(),
            JobKind::Train,
            "x".into(),
            Origin::Service,
            RunState::Queued,
        );
        r.task = Some("l-a2".into());
        runs.insert(r.id.clone(), r);
        let text = render(&runs);
        assert!(
            text.contains("learner_runs{state=\"queued\"} 1\n"),
            "{text}"
        );
        assert!(
            text.contains("learner_runs{state=\"failed\"} 0\n"),
            "{text}"
        );
        assert!(
            text.contains("learner_run_steps{run=\"a\\\"b\",task=\"l-a2\",method=\"\"} 0\n"),
            "{text}"
        );
        // No episodes yet: no success rate sample rather than a made-up 0.
        assert!(!text.contains("learner_run_success_rate{"), "{text}");
    }
}

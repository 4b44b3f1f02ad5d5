//! Experiment specs (`configs/experiments/<name>.toml`) and their expansion into runs.
//!
//! A spec lists blocks of runs (`[[runs]]`: tasks x methods x seeds, optionally a variant name
//! and learner-config overrides) and the figures and tables of the report. Every run's learner
//! config is resolved here, once: the base config (`base_config`, else `configs/learner.toml`
//! if it exists, else the built-in defaults), then the spec's `total_steps`, its `[overrides]`,
//! the block's `total_steps` and `overrides`, and finally the run's task, method and seed. The
//! resolved config is what a local run writes into its run directory and what the emitted
//! cluster jobs carry, so both train exactly the same runs.

use crate::insertion::build::method_name;
use anyhow::Context;
use serde::Deserialize;
use shared::config::{
    ConfigError, ControllerConfig, LearnerConfig, Method, Validate, Validator, line_column,
    span_of_field,
};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// Where an experiment's base configs come from when the spec names none (as `learner train`).
pub const DEFAULT_LEARNER_CONFIG: &str = "configs/learner.toml";
pub const DEFAULT_CONTROLLER_CONFIG: &str = "configs/controller.toml";

/// Learner-config keys that the run matrix sets; an override of them would be ambiguous.
const MATRIX_KEYS: [&str; 3] = ["task", "method", "seed"];

/// One experiment spec file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    /// Name of the experiment (run directory `runs/experiments/<name>`, job names); default the
    /// file name without `.toml`.
    #[serde(default)]
    pub name: Option<String>,
    /// One paragraph for the report's head.
    #[serde(default)]
    pub description: String,
    /// Seeds of every block that does not list its own.
    pub seeds: Vec<u64>,
    /// Training steps of every run (overridable per block).
    #[serde(default)]
    pub total_steps: Option<u64>,
    /// Learner config the runs start from, relative to the current directory.
    #[serde(default)]
    pub base_config: Option<PathBuf>,
    /// Controller config of every run, relative to the current directory.
    #[serde(default)]
    pub controller_config: Option<PathBuf>,
    /// Learner-config keys set for every run (any key of `configs/learner.toml`).
    #[serde(default)]
    pub overrides: toml::Table,
    pub runs: Vec<RunBlock>,
    #[serde(default)]
    pub report: ReportSpec,
    #[serde(default)]
    pub eval: EvalSpec,
    #[serde(default)]
    pub cluster: ClusterSpec,
    /// The spec file, for error messages (set by [`Spec::load`]).
    #[serde(skip)]
    pub file: PathBuf,
    #[serde(skip)]
    text: String,
}

/// `[[runs]]`: every task x method x seed of the block is one run.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunBlock {
    pub tasks: Vec<String>,
    pub methods: Vec<Method>,
    /// Suffix of the block's run names (`<task>-<method>-<variant>-s<seed>`); tells runs with
    /// the same task and method but different overrides apart.
    #[serde(default)]
    pub variant: Option<String>,
    /// Seeds of this block; default the spec's `seeds`.
    #[serde(default)]
    pub seeds: Option<Vec<u64>>,
    #[serde(default)]
    pub total_steps: Option<u64>,
    /// Learner-config keys set for this block's runs, applied after the spec's `overrides`.
    #[serde(default)]
    pub overrides: toml::Table,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReportSpec {
    #[serde(default)]
    pub figures: Vec<FigureSpec>,
    #[serde(default)]
    pub tables: Vec<TableKind>,
}

/// One figure of the report: `report/<id>.png`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FigureSpec {
    /// File name (without `.png`) and anchor; letters, digits, `-` and `_`.
    pub id: String,
    pub kind: FigureKind,
    #[serde(default)]
    pub title: String,
    /// Run groups (`<task>-<method>[-<variant>]`, a run name without its seed) drawn, in order.
    /// Empty for `collision-bars`: every group of the spec.
    #[serde(default)]
    pub series: Vec<String>,
    /// Legend labels, one per series; default the group names.
    #[serde(default)]
    pub labels: Vec<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FigureKind {
    /// Success rate over the last 20 episodes against training steps: the mean over seeds and
    /// a min-max band (Figures 6, 7, 12-14).
    SuccessCurve,
    /// Collision percentage during training, one bar per group with the seeds' min-max
    /// (Figure 8).
    CollisionBars,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TableKind {
    /// Steps to converge per group: mean, min, max over the converged seeds.
    Converge,
    /// Collision percentage during training per group.
    Collision,
    /// The paper's Table 1: evaluation per start-pose group (runs `learner eval` per run).
    Table1,
}

/// `[eval]`: the Table 1 protocol's settings, passed to `learner eval`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalSpec {
    /// Trials per start-pose group (paper: 20).
    pub episodes_per_group: u32,
    pub seed: u64,
    /// Which checkpoint of each run: `last` (the end of training, as the paper evaluates) or
    /// `best` (the run's best policy, `learner eval --checkpoint best`).
    pub checkpoint: EvalCheckpoint,
    /// `deterministic` (tanh(mu)), `stochastic` (the policy as in training), or `validation`
    /// (each run as its own `[validation] policy` checked it): `learner eval --policy`.
    pub policy: EvalPolicyChoice,
}

/// `[eval] policy`: one policy for every run, or each run's own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EvalPolicyChoice {
    Deterministic,
    Stochastic,
    /// The policy the run's validation checks ran, which chose its `best/` (deterministic for a
    /// run without checks): `learner eval` without `--policy`. Why: where the runs of one spec
    /// validate differently (A3 stochastically, the others deterministically; docs/RESULTS.md,
    /// "A3 validated and evaluated by the stochastic policy"), one policy for all evaluates some
    /// runs' bests as they were not chosen.
    Validation,
}

impl EvalPolicyChoice {
    /// The one policy for every run; none for `validation`.
    fn fixed(self) -> Option<shared::config::EvalPolicy> {
        use shared::config::EvalPolicy;
        match self {
            Self::Deterministic => Some(EvalPolicy::Deterministic),
            Self::Stochastic => Some(EvalPolicy::Stochastic),
            Self::Validation => None,
        }
    }

    /// The policy `learner eval` runs for a run with `config`.
    pub fn for_run(self, config: &LearnerConfig) -> shared::config::EvalPolicy {
        self.fixed()
            .unwrap_or_else(|| config.validation.checked_policy())
    }

    /// `learner eval`'s `--policy` value; none for `validation`, whose default is the run's.
    pub fn flag(self) -> Option<&'static str> {
        self.fixed().map(shared::config::EvalPolicy::name)
    }
}

/// `[eval] checkpoint`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EvalCheckpoint {
    Last,
    Best,
}

impl EvalCheckpoint {
    pub fn name(self) -> &'static str {
        match self {
            Self::Last => "last",
            Self::Best => "best",
        }
    }
}

impl Default for EvalSpec {
    fn default() -> Self {
        Self {
            episodes_per_group: 20,
            seed: 1_000_000,
            checkpoint: EvalCheckpoint::Last,
            policy: EvalPolicyChoice::Deterministic,
        }
    }
}

/// `[cluster]`: defaults of `learner experiment emit`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClusterSpec {
    /// Wall-clock limit of one run (Slurm `--time`, Kubernetes `activeDeadlineSeconds`),
    /// `HH:MM:SS`.
    pub time: String,
    /// Runs at once on Kubernetes (the Job's `parallelism`).
    pub parallelism: u32,
}

impl Default for ClusterSpec {
    fn default() -> Self {
        Self {
            time: "08:00:00".to_owned(),
            parallelism: 8,
        }
    }
}

/// Seconds of an `HH:MM:SS` (or `MM:SS`, or `SS`) duration.
pub fn parse_duration_s(s: &str) -> Option<u64> {
    let parts: Vec<&str> = s.split(':').collect();
    if parts.is_empty() || parts.len() > 3 {
        return None;
    }
    let mut total = 0u64;
    for p in parts {
        if p.is_empty() || !p.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        total = total.checked_mul(60)?.checked_add(p.parse().ok()?)?;
    }
    (total > 0).then_some(total)
}

/// A group of runs that differ only in their seed: one curve, bar or table row.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct GroupKey {
    pub task: String,
    pub method: String,
    pub variant: Option<String>,
}

impl GroupKey {
    /// `<task>-<method>[-<variant>]`.
    pub fn name(&self) -> String {
        match &self.variant {
            Some(v) => format!("{}-{}-{v}", self.task, self.method),
            None => format!("{}-{}", self.task, self.method),
        }
    }
}

/// One run of the experiment, fully resolved.
#[derive(Debug, Clone)]
pub struct PlannedRun {
    /// Directory name under the experiment's run directory: `<group>-s<seed>`.
    pub name: String,
    pub group: GroupKey,
    pub seed: u64,
    pub config: LearnerConfig,
}

/// Everything `run`, `collect` and `emit` need: the runs and the controller config they share.
#[derive(Debug, Clone)]
pub struct Plan {
    pub runs: Vec<PlannedRun>,
    pub controller: ControllerConfig,
}

impl Plan {
    /// The groups in the order they first appear in the spec.
    pub fn groups(&self) -> Vec<GroupKey> {
        let mut seen = BTreeSet::new();
        self.runs
            .iter()
            .filter(|r| seen.insert(r.group.clone()))
            .map(|r| r.group.clone())
            .collect()
    }
}

fn valid_name(s: &str) -> bool {
    !s.is_empty()
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

impl Spec {
    /// Reads and validates a spec; errors name the file, line and field.
    pub fn load(path: &Path) -> anyhow::Result<Spec> {
        let mut spec: Spec = shared::config::load(path)?;
        spec.file = path.to_owned();
        spec.text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        if spec.name.is_none() {
            let stem = path
                .file_stem()
                .and_then(|s| s.to_str())
                .filter(|s| valid_name(s))
                .with_context(|| {
                    format!(
                        "{}: the file name is not a valid experiment name; set `name`",
                        path.display()
                    )
                })?;
            spec.name = Some(stem.to_owned());
        }
        Ok(spec)
    }

    /// The experiment's name (validated by [`Spec::load`]).
    pub fn name(&self) -> &str {
        self.name.as_deref().unwrap_or("experiment")
    }

    fn error(&self, field: &str, message: String) -> anyhow::Error {
        ConfigError {
            file: self.file.clone(),
            location: span_of_field(&self.text, field).map(|s| line_column(&self.text, s.start)),
            field: Some(field.to_owned()),
            message,
        }
        .into()
    }

    fn wants_table(&self, t: TableKind) -> bool {
        self.report.tables.contains(&t)
    }

    /// Whether the report has Table 1, so every run is evaluated after training.
    pub fn wants_eval(&self) -> bool {
        self.wants_table(TableKind::Table1)
    }

    /// Group names of the spec's blocks, in order (without resolving configs).
    fn group_names(&self) -> Vec<String> {
        let mut names = Vec::new();
        for block in &self.runs {
            for task in &block.tasks {
                for &method in &block.methods {
                    let key = GroupKey {
                        task: task.clone(),
                        method: method_name(method).to_owned(),
                        variant: block.variant.clone(),
                    };
                    if !names.contains(&key.name()) {
                        names.push(key.name());
                    }
                }
            }
        }
        names
    }

    /// Loads the base learner config and the controller config: the spec's files, else the
    /// workspace defaults `learner train` would use.
    pub fn base_configs(&self) -> anyhow::Result<(LearnerConfig, ControllerConfig)> {
        fn load<T>(explicit: Option<&Path>, default_path: &str) -> anyhow::Result<T>
        where
            T: serde::de::DeserializeOwned + Validate + Default,
        {
            match explicit {
                Some(p) => Ok(shared::config::load(p)?),
                None if Path::new(default_path).exists() => Ok(shared::config::load(default_path)?),
                None => Ok(T::default()),
            }
        }
        Ok((
            load(self.base_config.as_deref(), DEFAULT_LEARNER_CONFIG)?,
            load(self.controller_config.as_deref(), DEFAULT_CONTROLLER_CONFIG)?,
        ))
    }

    /// Resolves every run's learner config from `base`; checks that the tasks exist and that
    /// the overrides are valid learner-config keys and values.
    pub fn plan_with(
        &self,
        base: &LearnerConfig,
        controller: ControllerConfig,
    ) -> anyhow::Result<Plan> {
        let mut base_table = toml::Table::try_from(base).context("serialising the base config")?;
        if let Some(steps) = self.total_steps {
            base_table.insert("total_steps".into(), toml::Value::Integer(steps as i64));
        }
        merge(&mut base_table, &self.overrides);
        self.check_config(&base_table, "overrides")?;
        let mut runs = Vec::new();
        let mut names = BTreeSet::new();
        for (b, block) in self.runs.iter().enumerate() {
            let mut block_table = base_table.clone();
            if let Some(steps) = block.total_steps {
                block_table.insert("total_steps".into(), toml::Value::Integer(steps as i64));
            }
            merge(&mut block_table, &block.overrides);
            self.check_config(&block_table, &format!("runs[{b}].overrides"))?;
            for (t, task) in block.tasks.iter().enumerate() {
                sim::load_task(task).map_err(|e| {
                    self.error(
                        &format!("runs[{b}].tasks[{t}]"),
                        format!("unknown task `{task}`: {e:#}"),
                    )
                })?;
                for &method in &block.methods {
                    for &seed in block.seeds.as_ref().unwrap_or(&self.seeds) {
                        let mut table = block_table.clone();
                        table.insert("task".into(), toml::Value::String(task.clone()));
                        table.insert(
                            "method".into(),
                            toml::Value::String(method_name(method).to_owned()),
                        );
                        table.insert("seed".into(), toml::Value::Integer(seed as i64));
                        let config = self.check_config(&table, &format!("runs[{b}]"))?;
                        let group = GroupKey {
                            task: task.clone(),
                            method: method_name(method).to_owned(),
                            variant: block.variant.clone(),
                        };
                        let name = format!("{}-s{seed}", group.name());
                        if !names.insert(name.clone()) {
                            return Err(self.error(
                                &format!("runs[{b}]"),
                                format!(
                                    "run `{name}` is listed twice; give one of the blocks a \
                                     `variant`"
                                ),
                            ));
                        }
                        runs.push(PlannedRun {
                            name,
                            group,
                            seed,
                            config,
                        });
                    }
                }
            }
        }
        Ok(Plan { runs, controller })
    }

    /// [`Spec::plan_with`] the base configs of [`Spec::base_configs`].
    pub fn plan(&self) -> anyhow::Result<Plan> {
        let (base, controller) = self.base_configs()?;
        self.plan_with(&base, controller)
    }

    /// Parses a merged config table as a learner config and validates it; errors point at
    /// `field` of the spec (the overrides that produced the table).
    fn check_config(&self, table: &toml::Table, field: &str) -> anyhow::Result<LearnerConfig> {
        let config: LearnerConfig =
            toml::Value::Table(table.clone())
                .try_into()
                .map_err(|e: toml::de::Error| {
                    self.error(
                        field,
                        format!("as a learner config: {}", e.message().trim()),
                    )
                })?;
        let mut v = Validator::default();
        config.validate(&mut v);
        if let Some((inner, message)) = v.into_problems().into_iter().next() {
            return Err(self.error(field, format!("learner config field `{inner}`: {message}")));
        }
        Ok(config)
    }
}

/// Deep merge: tables merge key by key, anything else replaces.
fn merge(into: &mut toml::Table, from: &toml::Table) {
    for (key, value) in from {
        match (into.get_mut(key), value) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            _ => {
                into.insert(key.clone(), value.clone());
            }
        }
    }
}

impl Validate for Spec {
    fn validate(&self, v: &mut Validator) {
        if let Some(name) = &self.name {
            v.check(valid_name(name), "name", || {
                format!("`{name}`: use letters, digits, `-` and `_`")
            });
        }
        check_seeds(v, "seeds", &self.seeds);
        if let Some(s) = self.total_steps {
            v.int_range("total_steps", s, 1, 1_000_000_000);
        }
        check_overrides(v, "overrides", &self.overrides);
        v.check(!self.runs.is_empty(), "runs", || {
            "needs at least one [[runs]] block".into()
        });
        for (b, block) in self.runs.iter().enumerate() {
            let field = |f: &str| format!("runs[{b}].{f}");
            v.check(!block.tasks.is_empty(), &field("tasks"), || {
                "needs at least one task".into()
            });
            v.check(!block.methods.is_empty(), &field("methods"), || {
                "needs at least one method".into()
            });
            if let Some(variant) = &block.variant {
                v.check(valid_name(variant), &field("variant"), || {
                    format!("`{variant}`: use letters, digits, `-` and `_`")
                });
            }
            if let Some(seeds) = &block.seeds {
                check_seeds(v, &field("seeds"), seeds);
            }
            if let Some(s) = block.total_steps {
                v.int_range(&field("total_steps"), s, 1, 1_000_000_000);
            }
            check_overrides(v, &field("overrides"), &block.overrides);
        }
        let groups = self.group_names();
        let mut ids = BTreeSet::new();
        for (i, fig) in self.report.figures.iter().enumerate() {
            let field = |f: &str| format!("report.figures[{i}].{f}");
            v.check(valid_name(&fig.id), &field("id"), || {
                format!("`{}`: use letters, digits, `-` and `_`", fig.id)
            });
            v.check(ids.insert(fig.id.clone()), &field("id"), || {
                format!("`{}` is used by two figures", fig.id)
            });
            v.check(
                fig.kind == FigureKind::CollisionBars || !fig.series.is_empty(),
                &field("series"),
                || "a success curve needs at least one series".into(),
            );
            for (j, s) in fig.series.iter().enumerate() {
                v.check(
                    groups.contains(s),
                    &format!("report.figures[{i}].series[{j}]"),
                    || {
                        format!(
                            "`{s}` is no run group of this spec; groups: {}",
                            groups.join(", ")
                        )
                    },
                );
            }
            v.check(
                fig.labels.is_empty() || fig.labels.len() == fig.series.len(),
                &field("labels"),
                || {
                    format!(
                        "{} labels for {} series",
                        fig.labels.len(),
                        fig.series.len()
                    )
                },
            );
        }
        v.int_range(
            "eval.episodes_per_group",
            self.eval.episodes_per_group.into(),
            1,
            100_000,
        );
        v.check(
            parse_duration_s(&self.cluster.time).is_some(),
            "cluster.time",
            || format!("`{}` is not HH:MM:SS", self.cluster.time),
        );
        v.int_range(
            "cluster.parallelism",
            self.cluster.parallelism.into(),
            1,
            100_000,
        );
    }
}

fn check_seeds(v: &mut Validator, field: &str, seeds: &[u64]) {
    v.check(!seeds.is_empty(), field, || {
        "needs at least one seed".into()
    });
    let unique: BTreeSet<_> = seeds.iter().collect();
    v.check(unique.len() == seeds.len(), field, || {
        "lists a seed twice".into()
    });
    for (i, &s) in seeds.iter().enumerate() {
        // TOML integers are signed 64-bit; keep seeds representable in the generated configs.
        v.int_range(&format!("{field}[{i}]"), s, 0, i64::MAX as u64);
    }
}

fn check_overrides(v: &mut Validator, field: &str, overrides: &toml::Table) {
    for key in MATRIX_KEYS {
        v.check(
            !overrides.contains_key(key),
            &format!("{field}.{key}"),
            || {
                format!(
                    "`{key}` is set by the run matrix (tasks, methods, seeds), not by overrides"
                )
            },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(text: &str) -> anyhow::Result<Spec> {
        let dir = tempfile::tempdir()?;
        let path = dir.path().join("t.toml");
        std::fs::write(&path, text)?;
        Spec::load(&path)
    }

    const SMALL: &str = r#"
seeds = [0, 1]
total_steps = 500
[overrides]
sac.hidden = [16, 16]
[[runs]]
tasks = ["l-a2"]
methods = ["admp", "none"]
[[runs]]
tasks = ["l-a2"]
methods = ["admp"]
variant = "demos1"
seeds = [3]
overrides = { demonstrations = 1, modular = { end_to_end = true } }
"#;

    #[test]
    fn blocks_expand_to_runs_with_merged_overrides() {
        let s = spec(SMALL).unwrap();
        assert_eq!(s.name(), "t");
        let plan = s
            .plan_with(&LearnerConfig::default(), ControllerConfig::default())
            .unwrap();
        let names: Vec<_> = plan.runs.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "l-a2-admp-s0",
                "l-a2-admp-s1",
                "l-a2-none-s0",
                "l-a2-none-s1",
                "l-a2-admp-demos1-s3"
            ]
        );
        let first = &plan.runs[0].config;
        assert_eq!(first.sac.hidden, [16, 16]);
        assert_eq!(first.total_steps, 500);
        assert_eq!(first.demonstrations, 6);
        assert_eq!(
            first.sac.batch_size, 256,
            "untouched keys keep the base value"
        );
        let variant = &plan.runs[4].config;
        assert_eq!(variant.seed, 3);
        assert_eq!(variant.demonstrations, 1);
        assert!(variant.modular.end_to_end);
        assert_eq!(
            variant.modular.kappa,
            LearnerConfig::default().modular.kappa,
            "tables merge key by key"
        );
        assert_eq!(variant.sac.hidden, [16, 16]);
        assert_eq!(plan.groups().len(), 3);
    }

    #[test]
    fn bad_overrides_and_series_name_the_field_and_line() {
        let bad_key = SMALL.replace("sac.hidden", "sac.hiden");
        let e = spec(&bad_key)
            .unwrap()
            .plan_with(&LearnerConfig::default(), ControllerConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("t.toml:4:") && e.contains("`overrides`"), "{e}");
        assert!(e.contains("hiden"), "{e}");

        let bad_value = SMALL.replace("demonstrations = 1", "demonstrations = 0");
        let e = spec(&bad_value)
            .unwrap()
            .plan_with(&LearnerConfig::default(), ControllerConfig::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("runs[1].overrides") && e.contains("demonstrations"),
            "{e}"
        );

        let matrix_key = SMALL.replace("demonstrations = 1", "seed = 1");
        let e = spec(&matrix_key).unwrap_err().to_string();
        assert!(e.contains("runs[1].overrides.seed"), "{e}");

        let figure = format!(
            "{SMALL}\n[[report.figures]]\nid = \"f\"\nkind = \"success-curve\"\nseries = [\"l-a2-demo\"]\n"
        );
        let e = spec(&figure).unwrap_err().to_string();
        assert!(
            e.contains("report.figures[0].series[0]") && e.contains("l-a2-admp-demos1"),
            "{e}"
        );

        let method = SMALL.replace("\"none\"", "\"nope\"");
        let e = spec(&method).unwrap_err().to_string();
        assert!(e.contains("t.toml:8:") && e.contains("nope"), "{e}");
    }

    #[test]
    fn duplicate_runs_and_unknown_tasks_are_errors() {
        let dup = SMALL
            .replace("variant = \"demos1\"\n", "")
            .replace("seeds = [3]", "");
        let e = spec(&dup)
            .unwrap()
            .plan_with(&LearnerConfig::default(), ControllerConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("l-a2-admp-s0") && e.contains("twice"), "{e}");
        let task = SMALL.replacen("\"l-a2\"", "\"l-z9\"", 1);
        let e = spec(&task)
            .unwrap()
            .plan_with(&LearnerConfig::default(), ControllerConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("runs[0].tasks[0]") && e.contains("l-z9"), "{e}");
    }

    #[test]
    fn eval_checkpoint_is_last_unless_the_spec_says_best() {
        assert_eq!(spec(SMALL).unwrap().eval.checkpoint, EvalCheckpoint::Last);
        let best = format!("{SMALL}\n[eval]\ncheckpoint = \"best\"\n");
        let s = spec(&best).unwrap();
        assert_eq!(s.eval.checkpoint, EvalCheckpoint::Best);
        let args = super::super::runner::eval_args("runs/x", &s.eval);
        let i = args.iter().position(|a| a == "--checkpoint").unwrap();
        assert_eq!(args[i + 1], "best");
        assert!(!args.contains(&"stochastic".to_owned()), "{args:?}");
        let stochastic = spec(&format!("{best}policy = \"stochastic\"\n")).unwrap();
        let args = super::super::runner::eval_args("runs/x", &stochastic.eval);
        let i = args.iter().position(|a| a == "--policy").unwrap();
        assert_eq!(args[i + 1], "stochastic");
        // `validation` leaves the choice to `learner eval`, which runs the run's own.
        let own = spec(&format!("{best}policy = \"validation\"\n")).unwrap();
        assert_eq!(own.eval.policy, EvalPolicyChoice::Validation);
        let args = super::super::runner::eval_args("runs/x", &own.eval);
        assert!(!args.contains(&"--policy".to_owned()), "{args:?}");
        let e = spec(&format!("{best}policy = \"greedy\"\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("greedy") && e.contains("validation"), "{e}");
        let e = spec(&format!("{SMALL}\n[eval]\ncheckpoint = \"first\"\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("first") && e.contains("checkpoint"), "{e}");
    }

    /// fig7.toml's and table1.toml's A4 ADMP runs are configs/learner-a4.toml's settings, and
    /// table1.toml's A3, USB and plug runs those of learner-a3.toml, learner-usb.toml and
    /// learner-plug.toml: the specs that reproduce the tables cannot drift from the configs the
    /// README trains with.
    #[test]
    fn shipped_specs_train_each_task_with_its_config() {
        let root = shared::workspace_root().join("configs");
        let base: LearnerConfig = shared::config::load(root.join("learner.toml")).unwrap();
        for (spec_file, task, config_file) in [
            ("fig7.toml", "l-a4", "learner-a4.toml"),
            ("table1.toml", "l-a4", "learner-a4.toml"),
            ("table1.toml", "l-a3", "learner-a3.toml"),
            ("table1.toml", "usb", "learner-usb.toml"),
            ("table1.toml", "plug", "learner-plug.toml"),
        ] {
            let spec = Spec::load(&root.join("experiments").join(spec_file)).unwrap();
            let plan = spec.plan_with(&base, ControllerConfig::default()).unwrap();
            let run = plan
                .runs
                .iter()
                .find(|r| r.config.task == task && r.config.method == Method::Admp)
                .unwrap_or_else(|| panic!("{spec_file} has no {task} ADMP run"));
            let mut expected: LearnerConfig = shared::config::load(root.join(config_file)).unwrap();
            expected.task = task.to_owned();
            expected.method = Method::Admp;
            expected.seed = run.config.seed;
            expected.total_steps = run.config.total_steps;
            expected.sac.cuda = run.config.sac.cuda;
            assert_eq!(
                run.config, expected,
                "{spec_file}'s {task} run differs from {config_file}"
            );
        }
    }

    #[test]
    fn durations() {
        assert_eq!(parse_duration_s("08:00:00"), Some(28_800));
        assert_eq!(parse_duration_s("90"), Some(90));
        assert_eq!(parse_duration_s("1:30"), Some(90));
        assert_eq!(parse_duration_s("8h"), None);
        assert_eq!(parse_duration_s("0:00"), None);
    }
}

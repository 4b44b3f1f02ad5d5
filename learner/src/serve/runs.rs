//! What the service knows about one run: its state, its episodes (read from the run
//! directory's `episodes.csv`, the file `learner train` appends to), its checkpoints and its
//! summary. Runs found on disk (earlier CLI runs, or runs of a previous service) are read the
//! same way as the runs the service starts.

use crate::insertion::metrics::{self, EpisodeRecord};
use crate::insertion::run::EpisodeRow;
use serde::Serialize;
use serde_json::{Value, json};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

/// A run directory whose `episodes.csv` or checkpoints changed this recently (and after its
/// `summary.json`) is taken to be training in a process the service did not start.
pub const EXTERNAL_ACTIVITY: Duration = Duration::from_secs(20);

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RunState {
    Queued,
    Running,
    Finished,
    Stopped,
    Failed,
}

impl RunState {
    pub const ALL: [RunState; 5] = [
        RunState::Queued,
        RunState::Running,
        RunState::Finished,
        RunState::Stopped,
        RunState::Failed,
    ];

    pub fn name(self) -> &'static str {
        match self {
            RunState::Queued => "queued",
            RunState::Running => "running",
            RunState::Finished => "finished",
            RunState::Stopped => "stopped",
            RunState::Failed => "failed",
        }
    }

    pub fn is_active(self) -> bool {
        matches!(self, RunState::Queued | RunState::Running)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum JobKind {
    /// `learner train` into the run's directory.
    Train,
    /// `learner eval` of another run's newest checkpoint (writes `<run>/eval.md`).
    Eval,
}

/// Who drives the run's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Origin {
    /// A child process of this service (or queued to become one).
    Service,
    /// Only its directory is known; its state is read from the files.
    Disk,
}

/// Identity of a file's content as far as polling cares: a rewrite by rename changes the inode,
/// an append changes the length, an in-place rewrite the modification time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct FileSig {
    len: u64,
    ino: u64,
    modified: Option<SystemTime>,
}

fn file_sig(path: &Path) -> Option<FileSig> {
    let m = std::fs::metadata(path).ok()?;
    Some(FileSig {
        len: m.len(),
        ino: m.ino(),
        modified: m.modified().ok(),
    })
}

/// What changed in the episode log since the last poll.
#[derive(Debug, PartialEq)]
pub enum EpisodeChange {
    None,
    /// These rows were appended.
    Appended(Vec<EpisodeRow>),
    /// The file was rewritten (a resumed run drops the rows logged after its checkpoint).
    Rewritten,
}

/// One run (or evaluation job) and what was last read of its directory.
#[derive(Debug)]
pub struct Run {
    pub id: String,
    pub kind: JobKind,
    pub dir: PathBuf,
    pub origin: Origin,
    pub state: RunState,
    pub task: Option<String>,
    pub method: Option<String>,
    pub seed: Option<u64>,
    pub total_steps: Option<u64>,
    pub rows: Vec<EpisodeRow>,
    records: Vec<EpisodeRecord>,
    csv_sig: Option<FileSig>,
    /// A row that did not parse, as `episodes.csv:<line>: <why>` (reading stops there).
    pub csv_problem: Option<String>,
    pub checkpoint_step: Option<u64>,
    pub summary: Option<Value>,
    summary_sig: Option<FileSig>,
    pub error: Option<String>,
    pub exit_code: Option<i32>,
    pub stop_requested: bool,
    /// For evaluation jobs: the evaluated run and the report once written.
    pub eval_of: Option<String>,
    pub report: Option<String>,
    /// Seconds since the epoch when the service learnt of the run (for ordering).
    pub created: f64,
}

fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn unix_of(t: SystemTime) -> f64 {
    t.duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

impl Run {
    pub fn new(id: String, kind: JobKind, dir: PathBuf, origin: Origin, state: RunState) -> Run {
        Run {
            id,
            kind,
            dir,
            origin,
            state,
            task: None,
            method: None,
            seed: None,
            total_steps: None,
            rows: Vec::new(),
            records: Vec::new(),
            csv_sig: None,
            csv_problem: None,
            checkpoint_step: None,
            summary: None,
            summary_sig: None,
            error: None,
            exit_code: None,
            stop_requested: false,
            eval_of: None,
            report: None,
            created: unix_now(),
        }
    }

    /// A run directory found on disk; `None` if `dir` does not look like one.
    pub fn from_disk(id: String, dir: PathBuf) -> Option<Run> {
        let looks_like_run = ["config.toml", "episodes.csv", "checkpoints"]
            .iter()
            .any(|f| dir.join(f).exists());
        if !looks_like_run {
            return None;
        }
        let created = std::fs::metadata(&dir)
            .and_then(|m| m.modified())
            .map_or_else(|_| unix_now(), unix_of);
        let mut run = Run::new(id, JobKind::Train, dir, Origin::Disk, RunState::Stopped);
        run.created = created;
        run.read_config();
        run.refresh();
        Some(run)
    }

    /// Task, method, seed and step budget from the run's `config.toml`, if readable.
    pub fn read_config(&mut self) {
        let path = self.dir.join("config.toml");
        if let Ok(cfg) = shared::config::load::<shared::config::LearnerConfig>(&path) {
            self.task = Some(cfg.task.clone());
            self.method = Some(crate::insertion::build::method_name(cfg.method).to_owned());
            self.seed = Some(cfg.seed);
            self.total_steps = Some(cfg.total_steps);
        }
    }

    pub fn log_path(&self) -> PathBuf {
        match self.kind {
            JobKind::Train => self.dir.join("train.log"),
            JobKind::Eval => self.dir.join("eval.log"),
        }
    }

    /// Re-reads whatever changed on disk; returns the episode log's change.
    pub fn refresh(&mut self) -> EpisodeChange {
        if self.kind == JobKind::Eval {
            return EpisodeChange::None;
        }
        let change = self.refresh_episodes();
        self.checkpoint_step = crate::sac::checkpoint::list(&self.dir.join("checkpoints"))
            .ok()
            .and_then(|l| l.last().map(|(step, _)| *step));
        let summary_path = self.dir.join("summary.json");
        let sig = file_sig(&summary_path);
        if sig != self.summary_sig {
            self.summary_sig = sig;
            self.summary = std::fs::read(&summary_path)
                .ok()
                .and_then(|b| serde_json::from_slice(&b).ok());
        }
        if self.origin == Origin::Disk {
            self.state = self.state_from_files();
        }
        change
    }

    fn refresh_episodes(&mut self) -> EpisodeChange {
        let path = self.dir.join("episodes.csv");
        let sig = file_sig(&path);
        if sig == self.csv_sig {
            return EpisodeChange::None;
        }
        self.csv_sig = sig;
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        let (rows, problem) = parse_episodes(&text);
        self.csv_problem = problem;
        let known = self.rows.len();
        let extends = rows.len() >= known && rows[..known] == self.rows[..];
        if extends {
            let new: Vec<EpisodeRow> = rows[known..].to_vec();
            for r in &new {
                self.records.push(r.record());
            }
            self.rows = rows;
            if new.is_empty() {
                EpisodeChange::None
            } else {
                EpisodeChange::Appended(new)
            }
        } else {
            self.records = rows.iter().map(EpisodeRow::record).collect();
            self.rows = rows;
            EpisodeChange::Rewritten
        }
    }

    /// The state of a run no process of ours drives.
    fn state_from_files(&self) -> RunState {
        let newest_activity = [
            self.csv_sig.and_then(|s| s.modified),
            std::fs::metadata(self.dir.join("checkpoints"))
                .and_then(|m| m.modified())
                .ok(),
        ]
        .into_iter()
        .flatten()
        .max();
        let summary_time = self.summary_sig.and_then(|s| s.modified);
        if let Some(t) = newest_activity
            && summary_time.is_none_or(|s| t > s)
            && t.elapsed().is_ok_and(|age| age < EXTERNAL_ACTIVITY)
        {
            return RunState::Running;
        }
        match &self.summary {
            Some(s) if s["interrupted"] == Value::Bool(false) => RunState::Finished,
            _ => RunState::Stopped,
        }
    }

    pub fn resumable(&self) -> bool {
        self.kind == JobKind::Train
            && !self.state.is_active()
            && self.dir.join("config.toml").is_file()
    }

    /// Environment steps done: the furthest of the last logged episode, the newest checkpoint
    /// and the summary.
    pub fn steps(&self) -> u64 {
        let logged = self.rows.last().map_or(0, |r| r.end_step);
        let summary = self.summary.as_ref().and_then(|s| s["steps"].as_u64());
        logged
            .max(self.checkpoint_step.unwrap_or(0))
            .max(summary.unwrap_or(0))
    }

    /// Training speed: the summary's for a finished process, else over the last 20 episodes of
    /// the current process (`wall_s` restarts at 0 when a run is resumed).
    pub fn steps_per_second(&self) -> Option<f64> {
        if !self.state.is_active()
            && let Some(s) = self
                .summary
                .as_ref()
                .and_then(|s| s["steps_per_second"].as_f64())
        {
            return Some(s);
        }
        let last = self.rows.last()?;
        let mut first = last;
        for r in self
            .rows
            .iter()
            .rev()
            .skip(1)
            .take(metrics::CONVERGENCE_WINDOW)
        {
            if r.wall_s > first.wall_s {
                break;
            }
            first = r;
        }
        let dt = last.wall_s - first.wall_s;
        (dt > 0.0).then(|| (last.end_step - first.end_step) as f64 / dt)
    }

    pub fn success_rate(&self) -> Option<f64> {
        self.rows.last().map(|r| r.success_rate_20)
    }

    pub fn collision_pct(&self) -> Option<f64> {
        self.rows.last().map(|r| r.collision_pct)
    }

    pub fn episodes(&self) -> u64 {
        self.rows.last().map_or(0, |r| r.episode)
    }

    /// The JSON of `GET /api/runs/{id}` (also the data of `status` events).
    pub fn status(&self) -> Value {
        let last = self.rows.last();
        json!({
            "id": self.id,
            "kind": self.kind,
            "state": self.state,
            "origin": self.origin,
            "dir": self.dir.display().to_string(),
            "task": self.task,
            "method": self.method,
            "seed": self.seed,
            "total_steps": self.total_steps,
            "steps": self.steps(),
            "episodes": self.episodes(),
            "success_rate": self.success_rate(),
            "collision_pct": self.collision_pct(),
            "steps_per_second": self.steps_per_second(),
            "steps_to_converge": metrics::steps_to_converge(&self.records),
            "last_return": last.map(|r| r.episode_return),
            "last_outcome": last.map(|r| r.outcome.clone()),
            "dmp_frozen": last.map(|r| r.dmp_frozen),
            "checkpoint_step": self.checkpoint_step,
            "resumable": self.resumable(),
            "stop_requested": self.stop_requested,
            "exit_code": self.exit_code,
            "error": self.error,
            "csv_problem": self.csv_problem,
            "eval_of": self.eval_of,
            "report": self.report,
            "created": self.created,
        })
    }
}

/// Complete rows of `episodes.csv`: a half-written last line is left for the next poll, and a
/// row that does not parse stops the reading with the line named.
pub fn parse_episodes(text: &str) -> (Vec<EpisodeRow>, Option<String>) {
    let complete = text.rfind('\n').map_or("", |i| &text[..=i]);
    let mut reader = csv::Reader::from_reader(complete.as_bytes());
    let mut rows = Vec::new();
    for (i, row) in reader.deserialize::<EpisodeRow>().enumerate() {
        match row {
            Ok(r) => rows.push(r),
            Err(e) => return (rows, Some(format!("episodes.csv:{}: {e}", i + 2))),
        }
    }
    (rows, None)
}

/// The last line of a log that says `error:` (what `learner` prints before it exits with 1),
/// else its last non-empty line.
pub fn last_error_line(log: &Path) -> Option<String> {
    let text = std::fs::read_to_string(log).ok()?;
    let lines: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    lines
        .iter()
        .rev()
        .find(|l| l.starts_with("error:"))
        .or(lines.last())
        .map(|l| l.chars().take(2000).collect())
}

/// A run id is a directory name under `runs_dir`: no separators, no leading dot.
pub fn valid_id(id: &str) -> bool {
    let mut chars = id.chars();
    chars.next().is_some_and(|c| c.is_ascii_alphanumeric())
        && id.len() <= 100
        && chars.all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "episode,end_step,steps,outcome,episode_return,peak_force,final_distance,success_rate_20,collision_pct,dmp_frozen,wall_s\n";

    fn row(ep: u64, wall: f64) -> String {
        format!(
            "{ep},{},50,time_limit,-12.5,3.0,0.01,0.0,0.0,false,{wall}\n",
            ep * 50
        )
    }

    #[test]
    fn partial_last_line_waits_and_bad_rows_are_named() {
        let text = format!("{HEADER}{}{}3,150,5", row(1, 1.0), row(2, 2.0));
        let (rows, problem) = parse_episodes(&text);
        assert_eq!(rows.len(), 2);
        assert_eq!(problem, None);
        let text = format!("{HEADER}{}2,100,x,success,1,1,1,1,1,false,1\n", row(1, 1.0));
        let (rows, problem) = parse_episodes(&text);
        assert_eq!(rows.len(), 1);
        assert!(problem.unwrap().starts_with("episodes.csv:3:"));
    }

    #[test]
    fn appends_are_reported_and_rewrites_detected() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("episodes.csv");
        std::fs::write(&csv, format!("{HEADER}{}", row(1, 1.0))).unwrap();
        let mut run = Run::from_disk("r".into(), dir.path().to_owned()).unwrap();
        assert_eq!(run.episodes(), 1);
        std::fs::write(
            &csv,
            format!("{HEADER}{}{}{}", row(1, 1.0), row(2, 2.0), row(3, 3.0)),
        )
        .unwrap();
        match run.refresh() {
            EpisodeChange::Appended(new) => {
                assert_eq!(new.iter().map(|r| r.episode).collect::<Vec<_>>(), [2, 3])
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(run.steps_per_second(), Some(50.0));
        // A resume keeps the rows up to its checkpoint and restarts wall_s.
        std::fs::write(&csv, format!("{HEADER}{}{}", row(1, 1.0), row(2, 0.5))).unwrap();
        assert_eq!(run.refresh(), EpisodeChange::Rewritten);
        assert_eq!(run.episodes(), 2);
        assert_eq!(run.refresh(), EpisodeChange::None);
    }

    #[test]
    fn ids_are_plain_directory_names() {
        for ok in ["l-a2-none-s4", "run_1.b", "A"] {
            assert!(valid_id(ok), "{ok}");
        }
        for bad in ["", "..", ".hidden", "a/b", "a b", "-x", &"x".repeat(101)] {
            assert!(!valid_id(bad), "{bad}");
        }
    }
}

//! `learner serve`'s configuration (`configs/serve.toml`), parsed and validated like every other
//! config of the project: unknown keys and bad values are errors that name the file, the line
//! and the field.

use serde::{Deserialize, Serialize};
use shared::config::{Validate, Validator};
use std::net::SocketAddr;
use std::path::PathBuf;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServeConfig {
    /// Address and port of the HTTP API. Loopback by default: the API has no authentication.
    /// Port 0 picks a free port (the chosen address is printed on stderr).
    pub bind: String,
    /// Where run directories live: `<runs_dir>/<id>/`, the layout of `learner train --out`.
    pub runs_dir: PathBuf,
    /// Training and evaluation processes running at once; further runs wait as `queued`.
    pub max_concurrent_runs: u32,
    /// The `learner` binary spawned for runs; empty = this binary.
    pub learner_bin: PathBuf,
    /// Learner config that requests giving only `task`/`method`/`steps`/`seed` start from;
    /// empty = `configs/learner.toml` if it exists, else the built-in defaults (as `learner train`).
    pub learner_config: PathBuf,
    /// Controller config passed to new runs (`--controller-config`); empty = `learner train`'s
    /// default (`configs/controller.toml` if it exists).
    pub controller_config: PathBuf,
    /// libtorch threads per run (`--threads`); 0 = `learner train`'s default.
    pub threads_per_run: u32,
    /// iceoryx2 instance of the controller-rt daemon reported by `GET /api/controller`.
    pub instance: String,
    /// How long `GET /api/controller` waits for the daemon's answer.
    pub controller_timeout_ms: u64,
    /// How often run directories are polled for new episodes, checkpoints and new runs.
    pub poll_interval_ms: u64,
    /// Each Server-Sent Events response ends after this long and the browser reconnects at
    /// once, resuming after the last event it saw (`Last-Event-ID`); a forgotten tab or a
    /// buffering proxy thus never holds a stream for ever. 0 = never end.
    pub sse_max_stream_s: u64,
    /// On shutdown, child runs get SIGTERM (they checkpoint) and this long to exit before
    /// SIGKILL. Keep it below the unit's `TimeoutStopSec`.
    pub stop_timeout_s: u64,
}

impl Default for ServeConfig {
    fn default() -> Self {
        Self {
            bind: "127.0.0.1:8470".to_owned(),
            runs_dir: PathBuf::from("runs"),
            max_concurrent_runs: 1,
            learner_bin: PathBuf::new(),
            learner_config: PathBuf::new(),
            controller_config: PathBuf::new(),
            threads_per_run: 0,
            instance: shared::services::DEFAULT_INSTANCE.to_owned(),
            controller_timeout_ms: 500,
            poll_interval_ms: 250,
            sse_max_stream_s: 300,
            stop_timeout_s: 60,
        }
    }
}

impl ServeConfig {
    pub fn bind_addr(&self) -> Option<SocketAddr> {
        self.bind.parse().ok()
    }
}

impl Validate for ServeConfig {
    fn validate(&self, v: &mut Validator) {
        v.check(self.bind_addr().is_some(), "bind", || {
            format!(
                "`{}` is not an IP address and port (e.g. \"127.0.0.1:8470\")",
                self.bind
            )
        });
        v.check(!self.runs_dir.as_os_str().is_empty(), "runs_dir", || {
            "must not be empty".into()
        });
        v.int_range(
            "max_concurrent_runs",
            self.max_concurrent_runs.into(),
            1,
            256,
        );
        v.int_range("threads_per_run", self.threads_per_run.into(), 0, 1024);
        v.check(!self.instance.is_empty(), "instance", || {
            "must not be empty".into()
        });
        v.int_range(
            "controller_timeout_ms",
            self.controller_timeout_ms,
            1,
            60_000,
        );
        v.int_range("poll_interval_ms", self.poll_interval_ms, 10, 60_000);
        v.int_range("sse_max_stream_s", self.sse_max_stream_s, 0, 86_400);
        v.int_range("stop_timeout_s", self.stop_timeout_s, 1, 3600);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::config::parse;

    #[test]
    fn defaults_and_the_shipped_file_are_valid() {
        parse::<ServeConfig>("", "serve.toml").unwrap();
        let shipped = shared::workspace_root().join("configs/serve.toml");
        let cfg: ServeConfig = shared::config::load(shipped).unwrap();
        assert_eq!(cfg.bind_addr().map(|a| a.ip().is_loopback()), Some(true));
    }

    #[test]
    fn bad_bind_names_file_line_and_field() {
        let e = parse::<ServeConfig>("runs_dir = \"r\"\nbind = \"localhost\"\n", "s.toml")
            .expect_err("not an address");
        assert_eq!(e.field.as_deref(), Some("bind"));
        assert!(e.to_string().starts_with("s.toml:2:8: field `bind`"), "{e}");
    }

    #[test]
    fn zero_concurrency_and_unknown_keys_are_rejected() {
        let e = parse::<ServeConfig>("max_concurrent_runs = 0\n", "s.toml").unwrap_err();
        assert_eq!(e.field.as_deref(), Some("max_concurrent_runs"), "{e}");
        assert_eq!(e.location.map(|l| l.0), Some(1), "{e}");
        let e = parse::<ServeConfig>("\nbnid = \"127.0.0.1:1\"\n", "s.toml").unwrap_err();
        assert!(e.message.contains("unknown field `bnid`"), "{e}");
        assert_eq!(e.location.map(|l| l.0), Some(2), "{e}");
    }
}

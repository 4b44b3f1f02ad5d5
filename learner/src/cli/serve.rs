//! `learner serve`: the HTTP API, web page and run manager (docs/serve.md).

use crate::serve::ServeConfig;
use anyhow::Context;
use clap::Args;
use shared::config::LearnerConfig;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Service config (`configs/serve.toml`); default that file if it exists, else the built-in
    /// defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override `bind` of the config (e.g. 127.0.0.1:0 for any free port).
    #[arg(long)]
    pub bind: Option<String>,
    /// Override `runs_dir` of the config.
    #[arg(long)]
    pub runs_dir: Option<PathBuf>,
}

pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    let mut cfg: ServeConfig = match &args.config {
        Some(p) => shared::config::load(p)?,
        None if Path::new("configs/serve.toml").exists() => {
            shared::config::load("configs/serve.toml")?
        }
        None => ServeConfig::default(),
    };
    if let Some(b) = args.bind {
        cfg.bind = b;
    }
    if let Some(r) = args.runs_dir {
        cfg.runs_dir = r;
    }
    // The overrides obey the same rules as the file.
    let mut v = shared::config::Validator::default();
    shared::config::Validate::validate(&cfg, &mut v);
    if let Some((field, msg)) = v.into_problems().into_iter().next() {
        anyhow::bail!("command-line override: field `{field}`: {msg}");
    }
    let base: LearnerConfig = if !cfg.learner_config.as_os_str().is_empty() {
        shared::config::load(&cfg.learner_config)?
    } else if Path::new("configs/learner.toml").exists() {
        shared::config::load("configs/learner.toml")?
    } else {
        LearnerConfig::default()
    };
    if !cfg.controller_config.as_os_str().is_empty() {
        // Checked now rather than in every run's log.
        let _: shared::config::ControllerConfig = shared::config::load(&cfg.controller_config)?;
    }
    let learner_bin = if cfg.learner_bin.as_os_str().is_empty() {
        this_binary()?
    } else {
        cfg.learner_bin.clone()
    };
    // iceoryx2 (GET /api/controller) warns about its defaults on every connect; errors only.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .thread_name("serve")
        .build()
        .context("starting the tokio runtime")?;
    runtime.block_on(crate::serve::serve(cfg, base, learner_bin))
}

/// This binary's path. Linux reports a binary replaced on disk since it started (an upgrade, a
/// rebuild) as `<path> (deleted)`; runs then start the new file at the same path.
fn this_binary() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("finding this binary to spawn runs with")?;
    let text = exe.to_string_lossy();
    match text.strip_suffix(" (deleted)") {
        Some(original) if Path::new(original).is_file() => Ok(PathBuf::from(original)),
        _ => Ok(exe),
    }
}

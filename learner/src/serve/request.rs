//! The bodies of `POST /api/runs` and `POST /api/runs/{id}/resume`, parsed and checked before
//! anything is written or spawned: every problem becomes a 4xx whose message names the field
//! (and, for inline TOML, the line and column).

use super::manager::{NewEval, NewTrain};
use serde_json::Value;
use shared::config::{LearnerConfig, Method, Validate, Validator};

/// A request the API refuses with 400, and why.
#[derive(Debug, PartialEq)]
pub struct BadRequest(pub String);

impl std::fmt::Display for BadRequest {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// A request body's fields, taken one by one so a wrong type names its field.
struct Fields {
    map: serde_json::Map<String, Value>,
    /// What the body may contain, for the unknown-field message.
    allowed: &'static [&'static str],
}

impl Fields {
    fn new(
        map: serde_json::Map<String, Value>,
        allowed: &'static [&'static str],
    ) -> Result<Fields, BadRequest> {
        if let Some(k) = map.keys().find(|k| !allowed.contains(&k.as_str())) {
            return Err(BadRequest(format!(
                "unknown field `{k}`, expected one of {}",
                allowed
                    .iter()
                    .map(|a| format!("`{a}`"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
        Ok(Fields { map, allowed })
    }

    fn string(&mut self, key: &str) -> Result<Option<String>, BadRequest> {
        debug_assert!(self.allowed.contains(&key));
        match self.map.remove(key) {
            None | Some(Value::Null) => Ok(None),
            Some(Value::String(s)) => Ok(Some(s)),
            Some(other) => Err(BadRequest(format!(
                "field `{key}`: expected a string, got {other}"
            ))),
        }
    }

    fn unsigned(&mut self, key: &str) -> Result<Option<u64>, BadRequest> {
        debug_assert!(self.allowed.contains(&key));
        match self.map.remove(key) {
            None | Some(Value::Null) => Ok(None),
            Some(Value::Number(n)) if n.as_u64().is_some() => Ok(n.as_u64()),
            Some(other) => Err(BadRequest(format!(
                "field `{key}`: expected a non-negative integer, got {other}"
            ))),
        }
    }
}

/// `{"kind": "train", ...}` (the default kind).
struct TrainRequest {
    /// Run id = directory name under `runs_dir`; default `<task>-<method>-s<seed>[-N]`.
    id: Option<String>,
    /// A whole learner config as TOML text (keys left out take the built-in defaults, as in
    /// `learner train --config`); without it the service's base config is used.
    config: Option<String>,
    task: Option<String>,
    method: Option<String>,
    steps: Option<u64>,
    seed: Option<u64>,
}

/// `POST /api/runs/{id}/resume`'s optional body.
#[derive(Debug, Default)]
pub struct ResumeRequest {
    /// New total step budget (must exceed the steps done).
    pub steps: Option<u64>,
}

pub enum StartRequest {
    Train(Box<NewTrain>),
    Eval(NewEval),
}

fn json_error(e: serde_json::Error) -> BadRequest {
    BadRequest(format!("malformed JSON body: {e}"))
}

fn parse_object(body: &[u8]) -> Result<serde_json::Map<String, Value>, BadRequest> {
    if body.iter().all(u8::is_ascii_whitespace) {
        return Err(BadRequest(
            "empty body: expected a JSON object such as {\"task\": \"l-a2\", \"method\": \"none\"}"
                .into(),
        ));
    }
    match serde_json::from_slice::<Value>(body).map_err(json_error)? {
        Value::Object(map) => Ok(map),
        other => Err(BadRequest(format!(
            "expected a JSON object, got {}",
            match other {
                Value::Array(_) => "an array",
                Value::String(_) => "a string",
                Value::Number(_) => "a number",
                Value::Bool(_) => "a boolean",
                _ => "null",
            }
        ))),
    }
}

/// Parses `method` the way a config file spells it.
fn parse_method(s: &str) -> Result<Method, BadRequest> {
    serde_json::from_value(Value::String(s.to_owned()))
        .map_err(|e| BadRequest(format!("field `method`: {e}")))
}

fn check_task(field: &str, name: &str) -> Result<(), BadRequest> {
    let known = sim::task_names();
    if known.iter().any(|k| k == name) {
        Ok(())
    } else {
        Err(BadRequest(format!(
            "field `{field}`: unknown task `{name}`; known tasks: {}",
            known.join(", ")
        )))
    }
}

/// Parses and checks `POST /api/runs`; `base` is the config of requests without inline TOML.
pub fn parse_start(body: &[u8], base: &LearnerConfig) -> Result<StartRequest, BadRequest> {
    let mut map = parse_object(body)?;
    let kind = match map.remove("kind") {
        None => "train".to_owned(),
        Some(Value::String(k)) => k,
        Some(other) => {
            return Err(BadRequest(format!(
                "field `kind`: expected \"train\" or \"eval\", got {other}"
            )));
        }
    };
    match kind.as_str() {
        "train" => {
            let mut f = Fields::new(
                map,
                &["kind", "id", "config", "task", "method", "steps", "seed"],
            )?;
            let req = TrainRequest {
                id: f.string("id")?,
                config: f.string("config")?,
                task: f.string("task")?,
                method: f.string("method")?,
                steps: f.unsigned("steps")?,
                seed: f.unsigned("seed")?,
            };
            resolve_train(req, base).map(|t| StartRequest::Train(Box::new(t)))
        }
        "eval" => {
            let mut f = Fields::new(
                map,
                &["kind", "run", "episodes_per_group", "seed", "checkpoint"],
            )?;
            let run = f
                .string("run")?
                .ok_or_else(|| BadRequest("missing field `run` (the run to evaluate)".into()))?;
            let episodes_per_group = f.unsigned("episodes_per_group")?.unwrap_or(20);
            if !(1..=10_000).contains(&episodes_per_group) {
                return Err(BadRequest(format!(
                    "field `episodes_per_group`: {episodes_per_group} is out of range [1, 10000]"
                )));
            }
            let checkpoint = f.string("checkpoint")?;
            if let Some(c) = &checkpoint
                && c != "best"
                && c != "last"
            {
                return Err(BadRequest(format!(
                    "field `checkpoint`: expected \"best\" or \"last\", got \"{c}\""
                )));
            }
            Ok(StartRequest::Eval(NewEval {
                run,
                episodes_per_group: episodes_per_group as u32,
                seed: f.unsigned("seed")?,
                checkpoint,
            }))
        }
        other => Err(BadRequest(format!(
            "field `kind`: unknown kind `{other}`; expected \"train\" or \"eval\""
        ))),
    }
}

fn resolve_train(req: TrainRequest, base: &LearnerConfig) -> Result<NewTrain, BadRequest> {
    let mut cfg = match &req.config {
        Some(text) => shared::config::parse::<LearnerConfig>(text, "config")
            .map_err(|e| BadRequest(format!("inline {e}")))?,
        None => base.clone(),
    };
    if let Some(t) = req.task {
        cfg.task = t;
    }
    if let Some(m) = &req.method {
        cfg.method = parse_method(m)?;
    }
    if let Some(s) = req.steps {
        cfg.total_steps = s;
    }
    if let Some(s) = req.seed {
        cfg.seed = s;
    }
    // The overrides obey the same rules as the file; `steps` is `total_steps` in a config.
    let mut v = Validator::default();
    cfg.validate(&mut v);
    if let Some((field, msg)) = v.into_problems().into_iter().next() {
        let field = if field == "total_steps" && req.steps.is_some() {
            "steps".to_owned()
        } else {
            field
        };
        return Err(BadRequest(format!("field `{field}`: {msg}")));
    }
    // Only known task names: a request must not make the service read arbitrary paths.
    check_task("task", &cfg.task)?;
    if let Some(b) = &cfg.base_task {
        check_task("base_task", b)?;
    }
    Ok(NewTrain {
        id: req.id,
        config: cfg,
    })
}

pub fn parse_resume(body: &[u8]) -> Result<ResumeRequest, BadRequest> {
    if body.iter().all(u8::is_ascii_whitespace) {
        return Ok(ResumeRequest::default());
    }
    let mut f = Fields::new(parse_object(body)?, &["steps"])?;
    let req = ResumeRequest {
        steps: f.unsigned("steps")?,
    };
    if req.steps == Some(0) {
        return Err(BadRequest(
            "field `steps`: 0 is out of range [1, 1000000000]".into(),
        ));
    }
    Ok(req)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bad(body: &str) -> String {
        match parse_start(body.as_bytes(), &LearnerConfig::default()) {
            Ok(_) => panic!("{body} was accepted"),
            Err(BadRequest(m)) => m,
        }
    }

    #[test]
    fn fields_override_the_base_config() {
        let body = br#"{"task": "l-a3", "method": "none", "steps": 300, "seed": 7}"#;
        let Ok(StartRequest::Train(t)) = parse_start(body, &LearnerConfig::default()) else {
            panic!("rejected")
        };
        assert_eq!(
            (
                t.config.task.as_str(),
                t.config.method,
                t.config.total_steps,
                t.config.seed
            ),
            ("l-a3", Method::None, 300, 7)
        );
    }

    #[test]
    fn inline_toml_is_the_whole_config() {
        let body = serde_json::json!({"config": "method = \"none\"\n[sac]\nhidden = [16, 16]\n"});
        let Ok(StartRequest::Train(t)) =
            parse_start(body.to_string().as_bytes(), &LearnerConfig::default())
        else {
            panic!("rejected")
        };
        assert_eq!(t.config.sac.hidden, [16, 16]);
        assert_eq!(t.config.task, "l-a2");
    }

    #[test]
    fn problems_are_named() {
        assert!(bad("{").starts_with("malformed JSON body"));
        assert!(bad("[1]").contains("an array"));
        assert!(bad("").starts_with("empty body"));
        assert!(bad(r#"{"taks": "l-a2"}"#).contains("unknown field `taks`"));
        assert!(bad(r#"{"task": "nope"}"#).contains("unknown task `nope`"));
        assert!(bad(r#"{"task": "../../etc/passwd.toml"}"#).contains("unknown task"));
        assert!(bad(r#"{"method": "magic"}"#).contains("field `method`"));
        assert!(bad(r#"{"steps": 0}"#).starts_with("field `steps`"));
        assert!(bad(r#"{"kind": "dance"}"#).contains("unknown kind `dance`"));
        assert!(bad(r#"{"kind": "eval"}"#).contains("missing field `run`"));
        assert!(
            bad(r#"{"kind": "eval", "run": "r", "checkpoint": "first"}"#)
                .contains("field `checkpoint`")
        );
        let toml = serde_json::json!({"config": "[sac]\ntau = 7.0\n"}).to_string();
        let m = bad(&toml);
        assert!(m.starts_with("inline config:2:7: field `sac.tau`"), "{m}");
        let toml = serde_json::json!({"config": "[sac\n"}).to_string();
        assert!(bad(&toml).starts_with("inline config:1:"), "{}", bad(&toml));
    }

    #[test]
    fn resume_body_is_optional() {
        assert_eq!(parse_resume(b"").unwrap().steps, None);
        assert_eq!(parse_resume(br#"{"steps": 500}"#).unwrap().steps, Some(500));
        assert!(parse_resume(br#"{"step": 500}"#).is_err());
        assert!(parse_resume(br#"{"steps": 0}"#).is_err());
    }
}

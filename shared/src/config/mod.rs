//! Configuration files (TOML) and their validation.
//!
//! Every config type is parsed with `deny_unknown_fields`, so a typo is an error, then validated
//! with [`Validate`]. Errors carry the file, the 1-based line and column and the dotted field path,
//! and print as `file:line:column: field `path`: message`, the form editors and terminals link.
//! A value that was left out and defaulted has no line; the error then says so.

mod controller;
mod learner;
mod task;

pub use controller::*;
pub use learner::*;
pub use task::*;

use serde::de::DeserializeOwned;
use std::fmt;
use std::path::{Path, PathBuf};
use toml::Spanned;
use toml::de::{DeTable, DeValue};

/// A config that was read, parsed and validated, or the first reason it could not be.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    /// File the error is in (or a label such as `<inline>` for text that came from no file).
    pub file: PathBuf,
    /// 1-based line and column of the offending value, if it appears in the file.
    pub location: Option<(usize, usize)>,
    /// Dotted path of the field, e.g. `gains.kp_pos_range`.
    pub field: Option<String>,
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        match self.location {
            Some((line, column)) => write!(f, ":{line}:{column}")?,
            None if self.field.is_some() => write!(f, " (value not in file, default used)")?,
            None => {}
        }
        if let Some(field) = &self.field {
            write!(f, ": field `{field}`")?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for ConfigError {}

/// Range and consistency checks of a parsed config.
pub trait Validate {
    /// Records every problem in `v`; field names are relative to the config's top level.
    fn validate(&self, v: &mut Validator);
}

/// Collects validation problems as (dotted field path, message).
#[derive(Debug, Default)]
pub struct Validator {
    prefix: Vec<String>,
    problems: Vec<(String, String)>,
}

impl Validator {
    fn path(&self, field: &str) -> String {
        let mut parts = self.prefix.clone();
        if !field.is_empty() {
            parts.push(field.to_owned());
        }
        parts.join(".")
    }

    /// Validates `inner` with its fields under `table`.
    pub fn nested(&mut self, table: &str, inner: &dyn Validate) {
        self.prefix.push(table.to_owned());
        inner.validate(self);
        self.prefix.pop();
    }

    pub fn fail(&mut self, field: &str, message: impl Into<String>) {
        let path = self.path(field);
        self.problems.push((path, message.into()));
    }

    pub fn check(&mut self, ok: bool, field: &str, message: impl FnOnce() -> String) {
        if !ok {
            self.fail(field, message());
        }
    }

    /// `value` must be finite and in `[min, max]`.
    pub fn range(&mut self, field: &str, value: f64, min: f64, max: f64) {
        self.check(
            value.is_finite() && (min..=max).contains(&value),
            field,
            || format!("{value} is out of range [{min}, {max}]"),
        );
    }

    /// Every element must be finite and in `[min, max]`; the failing index is named.
    pub fn range_each(&mut self, field: &str, values: &[f64], min: f64, max: f64) {
        for (i, &value) in values.iter().enumerate() {
            if !(value.is_finite() && (min..=max).contains(&value)) {
                self.fail(
                    &format!("{field}[{i}]"),
                    format!("{value} is out of range [{min}, {max}]"),
                );
                return;
            }
        }
    }

    /// `value` must be finite and strictly positive.
    pub fn positive(&mut self, field: &str, value: f64) {
        self.check(value.is_finite() && value > 0.0, field, || {
            format!("{value} must be positive")
        });
    }

    pub fn positive_each(&mut self, field: &str, values: &[f64]) {
        for (i, &value) in values.iter().enumerate() {
            if !(value.is_finite() && value > 0.0) {
                self.fail(
                    &format!("{field}[{i}]"),
                    format!("{value} must be positive"),
                );
                return;
            }
        }
    }

    /// An integer in `[min, max]`.
    pub fn int_range(&mut self, field: &str, value: u64, min: u64, max: u64) {
        self.check((min..=max).contains(&value), field, || {
            format!("{value} is out of range [{min}, {max}]")
        });
    }

    pub fn into_problems(self) -> Vec<(String, String)> {
        self.problems
    }
}

/// Reads, parses and validates a config file.
pub fn load<T: DeserializeOwned + Validate>(path: impl AsRef<Path>) -> Result<T, ConfigError> {
    let path = path.as_ref();
    let text = read_config_text(path)?;
    parse(&text, path)
}

fn read_config_text(path: &Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path).map_err(|e| ConfigError {
        file: path.to_owned(),
        location: None,
        field: None,
        message: format!("cannot read config file: {e}"),
    })
}

/// Reads the resolved `config.toml` that `learner train` writes into a run directory. Train
/// writes every key there, so a key the file lacks is newer than the run, which trained with
/// that key's behaviour from before it existed, not with today's default. The keys whose
/// default changed since: `hgcil.max_subgoal_rotation_deg` (5 deg since 2026-12-22) is 0, no
/// bound, `retreat.after_steps` (20 since 2026-12-25) is 0, no stall retreat, and
/// `retreat.in_training` (false since 2026-12-25) is true, the retreat in training as in
/// evaluation, for a run whose config.toml does not name them.
pub fn load_run_config(path: impl AsRef<Path>) -> Result<LearnerConfig, ConfigError> {
    let path = path.as_ref();
    let text = read_config_text(path)?;
    let mut cfg: LearnerConfig = parse(&text, path)?;
    if !names_key(&text, "hgcil", "max_subgoal_rotation_deg") {
        cfg.hgcil.max_subgoal_rotation_deg = 0.0;
    }
    if !names_key(&text, "retreat", "after_steps") {
        cfg.retreat.after_steps = 0;
    }
    if !names_key(&text, "retreat", "in_training") {
        cfg.retreat.in_training = true;
    }
    Ok(cfg)
}

/// Whether TOML text (already parsed once without error) sets `key` in table `table`.
fn names_key(text: &str, table: &str, key: &str) -> bool {
    toml::from_str::<toml::Table>(text)
        .is_ok_and(|t| t.get(table).and_then(|h| h.get(key)).is_some())
}

/// Parses and validates config text; `file` names it in errors.
pub fn parse<T: DeserializeOwned + Validate>(
    text: &str,
    file: impl AsRef<Path>,
) -> Result<T, ConfigError> {
    let file = file.as_ref().to_owned();
    let value: T = toml::from_str(text).map_err(|e| {
        let span = e.span();
        let field = span
            .as_ref()
            .and_then(|s| field_at_offset(text, s.start))
            .or_else(|| field_named_in_message(e.message()));
        ConfigError {
            file: file.clone(),
            location: span.map(|s| line_column(text, s.start)),
            field,
            message: e.message().trim().to_owned(),
        }
    })?;
    let mut v = Validator::default();
    value.validate(&mut v);
    if let Some((field, message)) = v.into_problems().into_iter().next() {
        return Err(ConfigError {
            location: span_of_field(text, &field).map(|s| line_column(text, s.start)),
            file,
            field: Some(field),
            message,
        });
    }
    Ok(value)
}

/// 1-based line and column (in characters) of a byte offset.
pub fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    (line, before[line_start..].chars().count() + 1)
}

fn field_named_in_message(message: &str) -> Option<String> {
    // serde's messages name the field in backticks: "missing field `name`", "unknown field `x`".
    let start = message.find('`')? + 1;
    let len = message[start..].find('`')?;
    Some(message[start..start + len].to_owned())
}

/// Byte span of the value of a dotted field path (`a.b[2].c`), if the field is in the text.
pub fn span_of_field(text: &str, field: &str) -> Option<std::ops::Range<usize>> {
    let doc = DeTable::parse(text).ok()?;
    let mut table: &DeTable = doc.get_ref();
    let mut found: Option<&Spanned<DeValue>> = None;
    for segment in field.split('.') {
        let (key, index) = match segment.split_once('[') {
            Some((key, rest)) => (key, rest.trim_end_matches(']').parse::<usize>().ok()),
            None => (segment, None),
        };
        let (_, value) = table.iter().find(|(k, _)| k.get_ref().as_ref() == key)?;
        let mut value = value;
        if let Some(i) = index {
            match value.get_ref() {
                DeValue::Array(items) => value = items.get(i).unwrap_or(value),
                _ => return Some(value.span()),
            }
        }
        found = Some(value);
        if let DeValue::Table(inner) = value.get_ref() {
            table = inner;
        }
    }
    found.map(|v| v.span())
}

/// The dotted path of the key whose key or value span contains `offset` (deepest match wins).
fn field_at_offset(text: &str, offset: usize) -> Option<String> {
    fn search(table: &DeTable, offset: usize, path: &mut Vec<String>) -> bool {
        for (key, value) in table.iter() {
            path.push(key.get_ref().as_ref().to_owned());
            if let DeValue::Table(inner) = value.get_ref()
                && search(inner, offset, path)
            {
                return true;
            }
            let span = value.span();
            if key.span().contains(&offset) || span.contains(&offset) || span.start == offset {
                return true;
            }
            path.pop();
        }
        false
    }
    let doc = DeTable::parse(text).ok()?;
    let mut path = Vec::new();
    search(doc.get_ref(), offset, &mut path).then(|| path.join("."))
}

#[cfg(test)]
mod tests;

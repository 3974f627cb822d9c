//! Scenario files: loading, overrides and validation of [`ScenarioConfig`].
//!
//! A scenario file is merged over the defaults (so a file names only what it changes),
//! overrides (`arena.obstacles.count = 5`) are merged over the file, and the result is
//! deserialised with `deny_unknown_fields` and validated. Every failure is a
//! [`ScenarioError`] naming the file, the key and the reason.

mod config;
mod validate;
pub use validate::MAX_GRID_SIZE;

pub use config::*;

use std::path::Path;

/// A scenario that cannot be used, with the file, the dotted key and the reason.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: `{key}`: {reason}")]
pub struct ScenarioError {
    /// The scenario file (or `<string>` / `<override>` for in-memory sources).
    pub file: String,
    /// Dotted key of the offending value (`robots.catcher.max_speed`), empty for syntax errors.
    pub key: String,
    /// What is wrong with it.
    pub reason: String,
}

impl ScenarioError {
    pub(crate) fn new(file: &str, key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self { file: file.to_string(), key: key.into(), reason: reason.into() }
    }
}

impl ScenarioConfig {
    /// Loads and validates a scenario file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, ScenarioError> {
        Self::from_file_with_overrides(path, &[])
    }

    /// Loads a scenario file, applies `overrides` (dotted key, TOML value) and validates.
    pub fn from_file_with_overrides(
        path: impl AsRef<Path>,
        overrides: &[(String, toml::Value)],
    ) -> Result<Self, ScenarioError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| ScenarioError::new(&file, "", format!("cannot read file: {e}")))?;
        Self::from_toml_str(&text, &file, overrides)
    }

    /// Parses scenario TOML text; `file` names the source in errors.
    pub fn from_toml_str(
        text: &str,
        file: &str,
        overrides: &[(String, toml::Value)],
    ) -> Result<Self, ScenarioError> {
        let user: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            ScenarioError::new(file, "", format!("invalid TOML: {}", e.message().trim()))
                .with_line(text, e.span())
        })?;
        let mut merged = Self::default().to_table();
        merge(&mut merged, user);
        for (key, value) in overrides {
            set_dotted(&mut merged, key, value.clone())
                .map_err(|reason| ScenarioError::new(file, key.clone(), reason))?;
        }
        Self::from_table(merged, file)
    }

    /// Deserialises a complete table (defaults already merged) and validates it.
    fn from_table(table: toml::Table, file: &str) -> Result<Self, ScenarioError> {
        let value = toml::Value::Table(table);
        let config: ScenarioConfig = serde_path_to_error::deserialize(value).map_err(|e| {
            let key = e.path().to_string();
            let key = if key == "." { String::new() } else { key };
            ScenarioError::new(file, key, e.into_inner().to_string())
        })?;
        config.validate().map_err(|(key, reason)| ScenarioError::new(file, key, reason))?;
        Ok(config)
    }

    /// The config as a TOML table (every field present).
    pub fn to_table(&self) -> toml::Table {
        match toml::Value::try_from(self) {
            Ok(toml::Value::Table(t)) => t,
            // NOTE: the config is plain data (numbers, strings, tables); it always serialises.
            _ => unreachable!("scenario config serialises to a table"),
        }
    }

    /// The config as TOML text (every field present).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// A copy with `overrides` applied and validated; `source` names it in errors.
    pub fn with_overrides(
        &self,
        overrides: &[(String, toml::Value)],
        source: &str,
    ) -> Result<Self, ScenarioError> {
        let mut table = self.to_table();
        for (key, value) in overrides {
            set_dotted(&mut table, key, value.clone())
                .map_err(|reason| ScenarioError::new(source, key.clone(), reason))?;
        }
        Self::from_table(table, source)
    }
}

impl ScenarioError {
    fn with_line(mut self, text: &str, span: Option<std::ops::Range<usize>>) -> Self {
        if let Some(span) = span {
            let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
            self.reason = format!("{} (line {line})", self.reason);
        }
        self
    }
}

/// Deep-merges `over` into `base`: tables merge key by key, anything else replaces.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// Sets `a.b.c = value` in `table`, creating missing intermediate tables.
fn set_dotted(table: &mut toml::Table, key: &str, value: toml::Value) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err("override key must be dotted names like `arena.obstacles.count`".into());
    }
    let (last, path) = parts.split_last().ok_or("empty override key")?;
    let mut cur = table;
    for (i, part) in path.iter().enumerate() {
        let entry = cur
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = match entry {
            toml::Value::Table(t) => t,
            _ => return Err(format!("`{}` is not a table", parts[..=i].join("."))),
        };
    }
    match (cur.get_mut(*last), value) {
        (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
        // NOTE: an integer given for a float field is the common case of an override.
        (Some(toml::Value::Float(_)), toml::Value::Integer(i)) => {
            cur.insert(last.to_string(), toml::Value::Float(i as f64));
        }
        (_, value) => {
            cur.insert(last.to_string(), value);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests;

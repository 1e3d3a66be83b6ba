//! Loading a [`Config`]: a TOML file (or the built-in defaults), then `--set a.b=c` overrides in
//! order, then validation. Every refusal names the key and where it came from (the file, or the
//! `--set` argument), in one line.

use super::{Config, InvalidValue};
use std::path::{Path, PathBuf};

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The config file could not be read.
    #[error("cannot read config file {path}")]
    Read { path: PathBuf, source: std::io::Error },
    /// The file is not valid TOML.
    #[error("config file {origin} is not valid TOML: {message}")]
    Syntax { origin: String, message: String },
    /// A `--set` argument is not `key.path=value`.
    #[error("bad override `--set {arg}`: {reason}")]
    BadOverride { arg: String, reason: String },
    /// A key that the schema does not have.
    #[error("unknown config key `{key}` in {origin}{hint}")]
    UnknownKey { key: String, origin: String, hint: String },
    /// A value of the wrong type or shape.
    #[error("bad value for config key `{key}` in {origin}: {message}")]
    BadValue { key: String, origin: String, message: String },
    /// A well-typed value outside its allowed range.
    #[error("bad value for config key `{key}` in {origin}: {reason}")]
    OutOfRange { key: String, origin: String, reason: String },
    /// A valid value that the process being started cannot run with.
    #[error("config key `{key}` = {value} cannot be used by {process}: {reason}")]
    Unusable { key: String, value: String, process: String, reason: String },
}

/// Loads `file` (or the defaults when `None`) and applies `overrides` (`key.path=value`, TOML
/// syntax for the value; a bare word is taken as a string).
pub fn load(file: Option<&Path>, overrides: &[String]) -> Result<Config, ConfigError> {
    let (text, origin) = match file {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
            (text, path.display().to_string())
        }
        None => (String::new(), "the built-in defaults".to_string()),
    };
    load_str(&text, &origin, overrides)
}

/// Like [`load`], from TOML text; `origin` names it in errors.
pub fn load_str(text: &str, origin: &str, overrides: &[String]) -> Result<Config, ConfigError> {
    let mut table: toml::Table = toml::from_str(text).map_err(|e| ConfigError::Syntax {
        origin: origin.to_string(),
        message: e.message().to_string(),
    })?;
    let mut set_keys = Vec::with_capacity(overrides.len());
    for arg in overrides {
        let (key, value) = parse_override(arg)?;
        insert_at(&mut table, &key, value)
            .map_err(|reason| ConfigError::BadOverride { arg: arg.clone(), reason })?;
        set_keys.push((key, arg.clone()));
    }
    let origin_of = |key: &str| -> String {
        set_keys
            .iter()
            .rev()
            .find(|(k, _)| {
                key == k || key.starts_with(&format!("{k}.")) || k.starts_with(&format!("{key}."))
            })
            .map(|(_, arg)| format!("`--set {arg}`"))
            .unwrap_or_else(|| origin.to_string())
    };

    let config: Config =
        serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
            let path = e.path().to_string();
            // toml appends "in `section`" on further lines; the path already says where.
            let message =
                e.inner().to_string().lines().next().unwrap_or_default().trim().to_string();
            classify(&path, &message, &origin_of)
        })?;
    config.validate().map_err(|InvalidValue { key, reason }| ConfigError::OutOfRange {
        origin: origin_of(&key),
        key,
        reason,
    })?;
    Ok(config)
}

/// Turns a serde error at `path` into an [`ConfigError::UnknownKey`] or a
/// [`ConfigError::BadValue`] naming the full key.
fn classify(path: &str, message: &str, origin_of: &dyn Fn(&str) -> String) -> ConfigError {
    // serde's wording: "unknown field `foo`, expected one of `a`, `b`".
    if let Some(rest) = message.strip_prefix("unknown field `") {
        let name = rest.split('`').next().unwrap_or_default();
        let parent = path.strip_suffix(name).unwrap_or(path).trim_end_matches('.');
        let key = if path.ends_with(name) || parent.is_empty() {
            if path.is_empty() || path == "." { name.to_string() } else { path.to_string() }
        } else {
            format!("{path}.{name}")
        };
        let hint =
            rest.split_once(", ").map(|(_, expected)| format!(" ({expected})")).unwrap_or_default();
        return ConfigError::UnknownKey { origin: origin_of(&key), key, hint };
    }
    let key = if path == "." { String::new() } else { path.to_string() };
    ConfigError::BadValue { origin: origin_of(&key), key, message: message.to_string() }
}

fn parse_override(arg: &str) -> Result<(String, toml::Value), ConfigError> {
    let bad =
        |reason: &str| ConfigError::BadOverride { arg: arg.to_string(), reason: reason.into() };
    let (key, raw) = arg.split_once('=').ok_or_else(|| bad("expected key.path=value"))?;
    let key = key.trim();
    if key.is_empty() || key.split('.').any(|part| part.is_empty()) {
        return Err(bad("the key is empty or has an empty part"));
    }
    let raw = raw.trim();
    // A TOML literal (number, bool, quoted string, array, inline table); else a bare string.
    let value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    Ok((key.to_string(), value))
}

fn insert_at(table: &mut toml::Table, key: &str, value: toml::Value) -> Result<(), String> {
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().expect("key has at least one part");
    let mut node = table;
    let mut walked = String::new();
    for part in parts {
        if !walked.is_empty() {
            walked.push('.');
        }
        walked.push_str(part);
        let entry =
            node.entry(part.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node =
            entry.as_table_mut().ok_or_else(|| format!("`{walked}` is a value, not a section"))?;
    }
    node.insert(last.to_string(), value);
    Ok(())
}

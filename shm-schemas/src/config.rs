//! The `[transport]` section of a task file, and how any section comes
//! out of a parsed file ([`section_of`], which `taskfile::TaskFile` uses).

use std::path::{Path, PathBuf};

use serde::Deserialize;
use serde::de::DeserializeOwned;

/// Why a config section could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The file is not TOML, or the section has a bad or unknown key.
    #[error("{path}: [{section}]: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The section being read.
        section: String,
        /// The parser's message; it names the key.
        message: String,
    },
    /// A key parsed but its value is out of range.
    #[error("{path}: [{section}] {key} = {value}: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The section.
        section: String,
        /// The key.
        key: &'static str,
        /// The value as written.
        value: String,
        /// What is allowed.
        reason: &'static str,
    },
}

/// The error for `key = value` of `[section]` in `path`, out of range.
pub fn invalid(
    path: &Path,
    section: &str,
    key: &'static str,
    value: impl ToString,
    reason: &'static str,
) -> ConfigError {
    ConfigError::Invalid {
        path: path.to_owned(),
        section: section.to_owned(),
        key,
        value: value.to_string(),
        reason,
    }
}

/// Section `section` of a parsed task file (`path` names it in errors).
///
/// A missing section gives `T::default()`; keys the struct does not know
/// are errors (every section struct says `deny_unknown_fields`).
pub fn section_of<T: DeserializeOwned + Default>(
    path: &Path,
    table: &toml::Table,
    section: &str,
) -> Result<T, ConfigError> {
    match table.get(section) {
        None => Ok(T::default()),
        Some(value) => T::deserialize(value.clone()).map_err(|e| ConfigError::Parse {
            path: path.to_owned(),
            section: section.to_owned(),
            message: e.to_string(),
        }),
    }
}

/// Section `section` of task-file text read from `path` (the section
/// types' own tests; binaries read whole files with `taskfile::TaskFile`).
pub fn parse_section<T: DeserializeOwned + Default>(
    path: &Path,
    text: &str,
    section: &str,
) -> Result<T, ConfigError> {
    let table: toml::Table = toml::from_str(text).map_err(|e| ConfigError::Parse {
        path: path.to_owned(),
        section: section.to_owned(),
        message: e.to_string(),
    })?;
    section_of(path, &table, section)
}

/// Sizes and timeouts of the shared-memory services. Every process of a
/// run must use the same values: iceoryx2 refuses to open a service with
/// settings it was not created with.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TransportConfig {
    /// Transitions each publisher may have queued at the learner before it
    /// has to wait.
    pub subscriber_buffer: usize,
    /// Most actors (transition publishers) in one run.
    pub max_actors: usize,
    /// How long a transition publisher waits for a full learner queue
    /// before the send fails and is counted as dropped.
    pub send_timeout_ms: u64,
    /// How long a transition publisher waits for a learner to connect.
    pub connect_timeout_ms: u64,
    /// Initial size of a weights sample; larger weights grow it.
    pub weights_initial_bytes: usize,
    /// Most weights subscribers (actors) in one run.
    pub max_weights_subscribers: usize,
}

impl Default for TransportConfig {
    fn default() -> Self {
        Self {
            subscriber_buffer: 256,
            max_actors: 8,
            send_timeout_ms: 2_000,
            connect_timeout_ms: 10_000,
            weights_initial_bytes: 1 << 20,
            max_weights_subscribers: 8,
        }
    }
}

impl TransportConfig {
    /// Checks ranges; `path` is only used to name the file in errors.
    pub fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let invalid =
            |key, value: String, reason| Err(invalid(path, "transport", key, value, reason));
        if !(1..=65_536).contains(&self.subscriber_buffer) {
            return invalid(
                "subscriber_buffer",
                self.subscriber_buffer.to_string(),
                "must be within 1..=65536",
            );
        }
        if !(1..=64).contains(&self.max_actors) {
            return invalid(
                "max_actors",
                self.max_actors.to_string(),
                "must be within 1..=64",
            );
        }
        if !(1..=64).contains(&self.max_weights_subscribers) {
            return invalid(
                "max_weights_subscribers",
                self.max_weights_subscribers.to_string(),
                "must be within 1..=64",
            );
        }
        if self.weights_initial_bytes == 0 {
            return invalid("weights_initial_bytes", "0".to_owned(), "must be positive");
        }
        if self.send_timeout_ms == 0 {
            return invalid("send_timeout_ms", "0".to_owned(), "must be positive");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<TransportConfig, ConfigError> {
        let path = Path::new("tasks/fixture.toml");
        let config: TransportConfig = parse_section(path, text, "transport")?;
        config.validate(path)?;
        Ok(config)
    }

    #[test]
    fn missing_section_is_the_default() {
        assert_eq!(
            parse("[other]\nx = 1\n").expect("default"),
            TransportConfig::default()
        );
    }

    #[test]
    fn values_are_read() {
        let c = parse("[transport]\nsubscriber_buffer = 16\nmax_actors = 2\n").expect("valid");
        assert_eq!(c.subscriber_buffer, 16);
        assert_eq!(c.max_actors, 2);
        assert_eq!(
            c.send_timeout_ms,
            TransportConfig::default().send_timeout_ms
        );
    }

    #[test]
    fn unknown_key_names_file_and_key() {
        let msg = parse("[transport]\nsubscriber_bufer = 16\n")
            .expect_err("unknown key")
            .to_string();
        assert!(msg.contains("tasks/fixture.toml"), "{msg}");
        assert!(msg.contains("subscriber_bufer"), "{msg}");
    }

    #[test]
    fn out_of_range_names_key_and_value() {
        let msg = parse("[transport]\nmax_actors = 0\n")
            .expect_err("range")
            .to_string();
        assert!(msg.contains("max_actors = 0"), "{msg}");
        let msg = parse("[transport]\nsend_timeout_ms = \"fast\"\n")
            .expect_err("type")
            .to_string();
        assert!(msg.contains("send_timeout_ms"), "{msg}");
    }
}

//! Edits to a user's TOML config that keep everything else in it, comments included.

use super::config::{Config, ConfigError};
use std::path::Path;

/// A value to set: `section` (dotted for nested tables), `key` and the number.
#[derive(Debug, Clone, PartialEq)]
pub struct Setting<'a> {
    /// Table, e.g. `actuator`.
    pub section: &'a str,
    /// Key in it, e.g. `max_velocity_deg_s`.
    pub key: &'a str,
    /// The value.
    pub value: f64,
}

/// Why a config could not be updated.
#[derive(Debug, thiserror::Error)]
pub enum EditError {
    /// The file could not be read or written.
    #[error("cannot update {path}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The file is not TOML.
    #[error("{path} is not valid TOML: {message}")]
    Syntax {
        /// The file.
        path: String,
        /// The parser's message.
        message: String,
    },
    /// A key on the way is a value, not a table.
    #[error("{path}: `{section}` is not a table")]
    NotATable {
        /// The file.
        path: String,
        /// The section.
        section: String,
    },
    /// The edited config would be invalid; the file is left as it was.
    #[error("the updated config would be invalid, so {path} was left as it was")]
    Invalid {
        /// The file.
        path: String,
        /// Why.
        #[source]
        source: ConfigError,
    },
}

/// Sets `settings` in the config file at `path`, keeping its other content and comments, and
/// writes it back atomically only if the result is still a valid config.
pub fn update_config(path: &Path, settings: &[Setting<'_>]) -> Result<(), EditError> {
    update_or_create_config(path, None, settings)
}

/// Checks, before an experiment, that `path` can take its results: an existing file must be
/// writable and its folder must take a new file (which this tries, and cleans up).
pub fn check_can_write_config(path: &Path) -> Result<(), EditError> {
    let io = |source| EditError::Io {
        path: path.display().to_string(),
        source,
    };
    if path.exists() {
        std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(io)?;
    }
    // The update is atomic (a temporary file beside F, then a rename): the folder must take a
    // new file too.
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map_or("config".into(), |n| n.to_string_lossy());
    let probe = dir.join(format!(".{name}.nxtbal-probe-{}", std::process::id()));
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&probe)
        .map_err(io)?;
    std::fs::remove_file(&probe).map_err(io)
}

/// As [`update_config`]; a missing file is first created from `template` (the commented robot
/// file of the config's model) when one is given.
pub fn update_or_create_config(
    path: &Path,
    template: Option<&str>,
    settings: &[Setting<'_>],
) -> Result<(), EditError> {
    let shown = path.display().to_string();
    let text = match (std::fs::read_to_string(path), template) {
        (Ok(text), _) => text,
        (Err(e), Some(template)) if e.kind() == std::io::ErrorKind::NotFound => {
            template.to_string()
        }
        (Err(source), _) => {
            return Err(EditError::Io {
                path: shown,
                source,
            })
        }
    };
    let mut doc: toml_edit::DocumentMut =
        text.parse()
            .map_err(|e: toml_edit::TomlError| EditError::Syntax {
                path: shown.clone(),
                message: e.to_string().trim().to_string(),
            })?;
    for s in settings {
        let mut table = doc.as_table_mut();
        for part in s.section.split('.') {
            let entry = table
                .entry(part)
                .or_insert_with(|| toml_edit::Item::Table(toml_edit::Table::new()));
            table = entry.as_table_mut().ok_or_else(|| EditError::NotATable {
                path: shown.clone(),
                section: s.section.to_string(),
            })?;
        }
        let mut value = toml_edit::Value::from(s.value);
        // Keep the comment that followed the old value on its line.
        if let Some(old) = table.get(s.key).and_then(|i| i.as_value()) {
            *value.decor_mut() = old.decor().clone();
        }
        table.insert(s.key, toml_edit::Item::Value(value));
    }
    let new_text = doc.to_string();
    Config::from_toml_str(&new_text, &shown, &[]).map_err(|source| EditError::Invalid {
        path: shown.clone(),
        source,
    })?;
    super::write_atomic(path, new_text.as_bytes()).map_err(|source| EditError::Io {
        path: shown,
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_comments_and_other_keys() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        std::fs::write(&path, super::super::config::SEED_CONFIG_TOML).unwrap();
        update_config(
            &path,
            &[
                Setting {
                    section: "actuator",
                    key: "max_velocity_deg_s",
                    value: 812.5,
                },
                Setting {
                    section: "gyro",
                    key: "offset_counts",
                    value: 601.25,
                },
            ],
        )
        .unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.contains("max_velocity_deg_s = 812.5   # velo_top, at full battery"),
            "{text}"
        );
        assert!(text.contains("# The seed's SimpleBalance model"));
        let c = Config::load(&path, &[]).unwrap();
        assert_eq!(c.actuator.max_velocity_deg_s, 812.5);
        assert_eq!(c.gyro.unwrap().offset_counts, Some(601.25));
        assert_eq!(c.actuator.max_accel_deg_s2, 200.0);
        // An invalid result leaves the file alone.
        let before = std::fs::read_to_string(&path).unwrap();
        let e = update_config(
            &path,
            &[Setting {
                section: "actuator",
                key: "max_accel_deg_s2",
                value: -1.0,
            }],
        );
        assert!(matches!(e, Err(EditError::Invalid { .. })));
        assert_eq!(std::fs::read_to_string(&path).unwrap(), before);
    }
}

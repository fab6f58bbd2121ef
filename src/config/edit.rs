//! Edits to a user's TOML config that keep everything else in it, comments included.

use super::{Config, ConfigError};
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
    let path = &resolve_symlinks(path).map_err(io)?;
    if path.exists() {
        std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(io)?;
    }
    // The update is atomic (a temporary file beside F, then a rename): the folder must take a
    // new file too.
    let dir = folder_of(path);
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
    let io = |source| EditError::Io {
        path: shown.clone(),
        source,
    };
    // A symlink is written through: its target is read and replaced, the link stays.
    let target = resolve_symlinks(path).map_err(io)?;
    // Two writers never lose an update: the read-modify-write holds an advisory lock on the
    // target's folder (the file itself is replaced by the rename, so a lock on it would not
    // hold across writers).
    let _lock = lock_folder_of(&target).map_err(io)?;
    let read =
        crate::io::read_input_file(&target, crate::io::MAX_INPUT_FILE_BYTES).and_then(|bytes| {
            String::from_utf8(bytes).map_err(|e| {
                std::io::Error::new(std::io::ErrorKind::InvalidData, format!("not UTF-8: {e}"))
            })
        });
    let text = match (read, template) {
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
    let parse = |text: &str| {
        text.parse::<toml_edit::DocumentMut>()
            .map_err(|e: toml_edit::TomlError| EditError::Syntax {
                path: shown.clone(),
                message: e.to_string().trim().to_string(),
            })
    };
    let mut doc = parse(&text)?;
    // A table the settings need and the file lacks, but whose header the file (a template)
    // holds commented out, `# [gyro]`: that header becomes the live one, so the values land
    // under it, above its commented hints, rather than in a new table beside a stale block.
    let mut text = text;
    let mut revived = false;
    for s in settings {
        let top = s.section.split('.').next().unwrap_or_default();
        if doc.get(top).is_some() {
            continue;
        }
        let commented = format!("# [{top}]");
        if let Some(at) = text
            .match_indices(&commented)
            .map(|(i, _)| i)
            .find(|&i| i == 0 || text.as_bytes()[i - 1] == b'\n')
        {
            // Same width, so a comment after it keeps its column.
            text.replace_range(at..at + commented.len(), &format!("[{top}]  "));
            revived = true;
        }
    }
    if revived {
        doc = parse(&text)?;
    }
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
        // Replace the value in place: the key keeps its decor (the comment lines above it) and
        // the value keeps the comment that followed it on its line. (`Table::insert` would
        // reset the key's decor, dropping the comment above.)
        match table.get_mut(s.key) {
            Some(item) => {
                if let Some(old) = item.as_value() {
                    *value.decor_mut() = old.decor().clone();
                    keep_comment_column(old, &mut value);
                }
                *item = toml_edit::Item::Value(value);
            }
            None => {
                table.insert(s.key, toml_edit::Item::Value(value));
            }
        }
    }
    let new_text = doc.to_string();
    Config::from_toml_str(&new_text, &shown, &[]).map_err(|source| EditError::Invalid {
        path: shown.clone(),
        source,
    })?;
    // write_atomic keeps the replaced file's mode.
    crate::io::write_atomic(&target, new_text.as_bytes()).map_err(|source| EditError::Io {
        path: shown,
        source,
    })
}

/// Pads or trims the spaces before `new`'s trailing comment so that the comment stays in the
/// column it had after `old` (at least one space is kept).
fn keep_comment_column(old: &toml_edit::Value, new: &mut toml_edit::Value) {
    let bare = |v: &toml_edit::Value| v.clone().decorated("", "").to_string().chars().count();
    let (old_len, new_len) = (bare(old), bare(new));
    let Some(suffix) = new
        .decor()
        .suffix()
        .and_then(|s| s.as_str())
        .map(str::to_string)
    else {
        return;
    };
    let comment = suffix.trim_start_matches(' ');
    if !comment.starts_with('#') {
        return;
    }
    let spaces = (suffix.len() - comment.len() + old_len)
        .saturating_sub(new_len)
        .max(1);
    new.decor_mut()
        .set_suffix(format!("{}{comment}", " ".repeat(spaces)));
}

/// Most symlinks followed before giving up (Linux's own limit).
const MAX_SYMLINKS: usize = 40;

/// `path` with its last component's symlinks followed (a dangling link gives the path it points
/// to, which an update then creates). Folders on the way are left to the system.
pub fn resolve_symlinks(path: &Path) -> std::io::Result<std::path::PathBuf> {
    let mut p = path.to_path_buf();
    for _ in 0..MAX_SYMLINKS {
        match std::fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => {
                let to = std::fs::read_link(&p)?;
                p = if to.is_absolute() {
                    to
                } else {
                    p.parent().unwrap_or(Path::new("")).join(to)
                };
            }
            _ => return Ok(p),
        }
    }
    Err(std::io::Error::other(format!(
        "{}: more than {MAX_SYMLINKS} symlinks",
        path.display()
    )))
}

/// The folder a file is in (`.` for a bare name).
fn folder_of(path: &Path) -> &Path {
    path.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// Takes an exclusive advisory lock that every config update of a file in `path`'s folder
/// takes, waiting for another holder; it is released when the returned file is dropped (or the
/// process ends, however it ends).
fn lock_folder_of(path: &Path) -> std::io::Result<std::fs::File> {
    let dir = folder_of(path);
    std::fs::create_dir_all(dir)?;
    // On Unix the folder itself is locked, so no lock file is left behind.
    #[cfg(unix)]
    let file = std::fs::File::open(dir)?;
    #[cfg(not(unix))]
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(false)
        .open(dir.join(".nxtbal-config.lock"))?;
    file.lock()?;
    Ok(file)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trailing_comment_keeps_its_column_and_a_commented_table_header_comes_alive() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("nxtbal.toml");
        std::fs::write(&path, super::super::NXTWAY_CONFIG_TOML).unwrap();
        let column = |text: &str, key: &str| {
            let line = text
                .lines()
                .find(|l| l.starts_with(&format!("{key} = ")))
                .unwrap_or_else(|| panic!("no {key} in\n{text}"))
                .to_string();
            (line.find('#'), line)
        };
        let before = std::fs::read_to_string(&path).unwrap();
        update_config(
            &path,
            &[
                Setting {
                    section: "robot",
                    key: "motor_inertia_kg_m2",
                    value: 0.001_709_4,
                },
                Setting {
                    section: "robot",
                    key: "body_mass_kg",
                    value: 0.7,
                },
                Setting {
                    section: "gyro",
                    key: "offset_counts",
                    value: 599.72,
                },
            ],
        )
        .unwrap();
        let after = std::fs::read_to_string(&path).unwrap();
        for key in ["motor_inertia_kg_m2", "body_mass_kg"] {
            let (was, _) = column(&before, key);
            let (now, line) = column(&after, key);
            assert_eq!(now, was, "{line}");
        }
        // The template's `# [gyro]` block is where the live table now is: one [gyro] header,
        // the value under it, the commented hints kept.
        assert_eq!(after.matches("[gyro]").count(), 1, "{after}");
        assert!(!after.contains("# [gyro]"), "{after}");
        let at = after.find("[gyro]").unwrap();
        assert!(after[at..].contains("offset_counts = 599.72"), "{after}");
        assert!(after.contains("# noise_std_counts = 0.2"), "{after}");
        let config = Config::load(&path, &[]).unwrap();
        assert_eq!(
            config.gyro.as_ref().map(|g| g.offset_counts),
            Some(Some(599.72))
        );
    }

    #[test]
    fn keeps_comments_and_other_keys() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        std::fs::write(&path, super::super::SEED_CONFIG_TOML).unwrap();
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

    fn one(section: &'static str, key: &'static str, value: f64) -> [Setting<'static>; 1] {
        [Setting {
            section,
            key,
            value,
        }]
    }

    #[test]
    fn a_comment_above_an_updated_key_stays() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        let text = super::super::SEED_CONFIG_TOML.replace(
            "max_velocity_deg_s",
            "# measured by hand, keep this note\nmax_velocity_deg_s",
        );
        std::fs::write(&path, text).unwrap();
        update_config(&path, &one("actuator", "max_velocity_deg_s", 812.5)).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.contains(
                "# measured by hand, keep this note\nmax_velocity_deg_s = 812.5   # velo_top"
            ),
            "{text}"
        );
    }

    #[cfg(unix)]
    #[test]
    fn a_symlink_is_written_through_and_the_mode_is_kept() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("real")).unwrap();
        let target = dir.path().join("real/robot.toml");
        std::fs::write(&target, super::super::SEED_CONFIG_TOML).unwrap();
        std::fs::set_permissions(&target, std::fs::Permissions::from_mode(0o600)).unwrap();
        let link = dir.path().join("robot.toml");
        std::os::unix::fs::symlink("real/robot.toml", &link).unwrap();
        check_can_write_config(&link).unwrap();
        update_config(&link, &one("actuator", "max_velocity_deg_s", 812.5)).unwrap();
        assert!(std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        let c = Config::load(&target, &[]).unwrap();
        assert_eq!(c.actuator.max_velocity_deg_s, 812.5);
        let mode = std::fs::metadata(&target).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600, "{mode:o}");
        // A dangling link: the update creates its target from the template.
        let dangling = dir.path().join("new.toml");
        std::os::unix::fs::symlink("real/new.toml", &dangling).unwrap();
        update_or_create_config(
            &dangling,
            Some(super::super::SEED_CONFIG_TOML),
            &one("actuator", "max_velocity_deg_s", 700.0),
        )
        .unwrap();
        assert!(std::fs::symlink_metadata(&dangling)
            .unwrap()
            .file_type()
            .is_symlink());
        let c = Config::load(&dir.path().join("real/new.toml"), &[]).unwrap();
        assert_eq!(c.actuator.max_velocity_deg_s, 700.0);
        // A loop of links is an error, not a hang.
        std::os::unix::fs::symlink("loop-b.toml", dir.path().join("loop-a.toml")).unwrap();
        std::os::unix::fs::symlink("loop-a.toml", dir.path().join("loop-b.toml")).unwrap();
        let e = update_config(
            &dir.path().join("loop-a.toml"),
            &one("actuator", "max_velocity_deg_s", 1.0),
        );
        assert!(matches!(e, Err(EditError::Io { .. })), "{e:?}");
    }

    #[test]
    fn concurrent_writers_lose_no_update() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        std::fs::write(&path, super::super::SEED_CONFIG_TOML).unwrap();
        const ROUNDS: usize = 150;
        let writers: Vec<_> = [
            ("actuator", "max_velocity_deg_s"),
            ("actuator", "max_accel_deg_s2"),
        ]
        .into_iter()
        .map(|(section, key)| {
            let path = path.clone();
            std::thread::spawn(move || {
                for k in 1..=ROUNDS {
                    update_config(&path, &one(section, key, 100.0 + k as f64)).unwrap();
                    // Each writer's own update is there right after it.
                    let c = Config::load(&path, &[]).unwrap();
                    let got = if key == "max_velocity_deg_s" {
                        c.actuator.max_velocity_deg_s
                    } else {
                        c.actuator.max_accel_deg_s2
                    };
                    assert!(got >= 100.0 + k as f64, "{key}: {got} after {k}");
                }
            })
        })
        .collect();
        for w in writers {
            w.join().unwrap();
        }
        let c = Config::load(&path, &[]).unwrap();
        assert_eq!(c.actuator.max_velocity_deg_s, 100.0 + ROUNDS as f64);
        assert_eq!(c.actuator.max_accel_deg_s2, 100.0 + ROUNDS as f64);
    }
}

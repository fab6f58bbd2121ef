//! The `nbc` compiler (NXC to `.rxe`): finding it, running it for the standard firmware, reading
//! its diagnostics, and checking the executable it writes.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Where to get nbc, for error messages.
pub const INSTALL_HINT: &str =
    "install the Debian package nbc (apt-get install nbc) or set deploy.nbc_path to the nbc binary";

/// One compiler message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Diagnostic {
    /// "Error" or "Warning".
    pub severity: String,
    /// The message.
    pub message: String,
    /// The file it is in (the program, or one of nbc's headers).
    pub file: String,
    /// The line in that file, 1-based.
    pub line: Option<u32>,
    /// The source text nbc quotes, when it does.
    pub excerpt: Option<String>,
}

impl std::fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.line {
            Some(l) => write!(f, "{} line {l}: {}", self.file, self.message)?,
            None => write!(f, "{}: {}", self.file, self.message)?,
        }
        if let Some(x) = &self.excerpt {
            write!(f, " (at `{x}`)")?;
        }
        Ok(())
    }
}

/// What went wrong compiling.
#[derive(Debug, thiserror::Error)]
pub enum NbcError {
    /// nbc is not on PATH.
    #[error("the NXC compiler nbc was not found on PATH; {INSTALL_HINT}")]
    NotOnPath,
    /// `deploy.nbc_path` names no file.
    #[error("deploy.nbc_path = {path:?} does not exist; {INSTALL_HINT}")]
    NoSuchFile {
        /// The path.
        path: PathBuf,
    },
    /// nbc could not be started.
    #[error("cannot run nbc at {path}; check that it is executable, or {INSTALL_HINT}")]
    Spawn {
        /// The path.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The program has errors.
    #[error("nbc found {} error(s) in {program}: {}", .errors.len(), first(.errors))]
    Compile {
        /// The program's name.
        program: String,
        /// The errors, in order.
        errors: Vec<Diagnostic>,
    },
    /// nbc failed without a message nxtbal understands.
    #[error("nbc failed (exit status {status}) without an error message; its output: {output}")]
    Failed {
        /// Its exit status.
        status: String,
        /// What it printed.
        output: String,
    },
    /// The file nbc wrote is not an NXT executable.
    #[error("nbc wrote a file that is not a valid NXT program: {0}")]
    BadRxe(#[from] RxeError),
    /// Scratch files could not be written or read.
    #[error("scratch file {path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
}

fn first(errors: &[Diagnostic]) -> String {
    let mut s = errors.first().map(ToString::to_string).unwrap_or_default();
    if errors.len() > 1 {
        s.push_str(&format!(" (and {} more)", errors.len() - 1));
    }
    s
}

impl NbcError {
    /// The compiler errors, when this is a compile failure.
    pub fn diagnostics(&self) -> &[Diagnostic] {
        match self {
            NbcError::Compile { errors, .. } => errors,
            _ => &[],
        }
    }
}

/// A located nbc.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Nbc {
    /// The binary.
    pub path: PathBuf,
}

/// A compiled program.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Compiled {
    /// The `.rxe` bytes.
    pub rxe: Vec<u8>,
    /// The header's version.
    pub version: RxeVersion,
    /// nbc's warnings.
    pub warnings: Vec<Diagnostic>,
}

impl Nbc {
    /// `configured` (`deploy.nbc_path`; empty means unset) or `nbc` on PATH.
    pub fn locate(configured: &str) -> Result<Nbc, NbcError> {
        if !configured.is_empty() {
            let path = PathBuf::from(configured);
            return if path.is_file() {
                Ok(Nbc { path })
            } else {
                Err(NbcError::NoSuchFile { path })
            };
        }
        let path_var = std::env::var_os("PATH").unwrap_or_default();
        find_on_path(&path_var, NBC_FILE_NAME)
            .map(|path| Nbc { path })
            .ok_or(NbcError::NotOnPath)
    }

    /// Compiles `source` for the standard firmware (no `-EF`). `program` names it in messages
    /// and diagnostics (e.g. `nxtbal.nxc`).
    pub fn compile(&self, source: &str, program: &str) -> Result<Compiled, NbcError> {
        // Removed when dropped, on every way out.
        let dir = tempfile::Builder::new()
            .prefix("nxtbal-nbc-")
            .tempdir()
            .map_err(|source| NbcError::Io {
                path: std::env::temp_dir(),
                source,
            })?;
        self.compile_in(dir.path(), source, program)
    }

    fn compile_in(&self, dir: &Path, source: &str, program: &str) -> Result<Compiled, NbcError> {
        let src = dir.join("program.nxc");
        let out = dir.join("program.rxe");
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| NbcError::Io { path, source }
        };
        std::fs::write(&src, source).map_err(io(&src))?;
        let output = Command::new(&self.path)
            .current_dir(dir)
            .arg("-sm-")
            .arg(format!("-O={}", out.display()))
            .arg(&src)
            .output()
            .map_err(|source| NbcError::Spawn {
                path: self.path.clone(),
                source,
            })?;
        let text = format!(
            "{}\n{}",
            String::from_utf8_lossy(&output.stderr),
            String::from_utf8_lossy(&output.stdout)
        );
        let src_name = src.display().to_string();
        let diagnostics: Vec<Diagnostic> = parse_diagnostics(&text)
            .into_iter()
            .map(|mut d| {
                if d.file == src_name || d.file.ends_with("program.nxc") {
                    d.file = program.to_string();
                }
                d
            })
            .collect();
        let (errors, warnings): (Vec<_>, Vec<_>) = diagnostics
            .into_iter()
            .partition(|d| d.severity != "Warning");
        if !errors.is_empty() {
            return Err(NbcError::Compile {
                program: program.to_string(),
                errors,
            });
        }
        if !output.status.success() || !out.is_file() {
            return Err(NbcError::Failed {
                status: output
                    .status
                    .code()
                    .map_or("killed".into(), |c| c.to_string()),
                output: text.trim().chars().take(2000).collect(),
            });
        }
        let rxe = crate::io::read_input_file(&out, crate::vm::rxe::MAX_RXE_BYTES as u64)
            .map_err(io(&out))?;
        let version = check_rxe(&rxe)?;
        Ok(Compiled {
            rxe,
            version,
            warnings,
        })
    }
}

/// The compiler's file name on this platform.
pub const NBC_FILE_NAME: &str = if cfg!(windows) { "nbc.exe" } else { "nbc" };

/// The first `name` that is a file in the folders of `path_var` (a PATH value).
pub fn find_on_path(path_var: &std::ffi::OsStr, name: &str) -> Option<PathBuf> {
    std::env::split_paths(path_var)
        .map(|dir| dir.join(name))
        .find(|p| p.is_file())
}

/// Reads nbc's messages:
///
/// ```text
/// # Error: Undefined Identifier y
/// File "/tmp/x/program.nxc" ; line 3
/// #    x = y +
/// #----------------------------------------------------------
/// ```
pub fn parse_diagnostics(text: &str) -> Vec<Diagnostic> {
    let mut out: Vec<Diagnostic> = Vec::new();
    let mut lines = text.lines().peekable();
    while let Some(line) = lines.next() {
        let line = line.trim_end();
        let (severity, message) = if let Some(m) = line.strip_prefix("# Error:") {
            ("Error", m)
        } else if let Some(m) = line.strip_prefix("# Warning:") {
            ("Warning", m)
        } else {
            continue;
        };
        let mut d = Diagnostic {
            severity: severity.into(),
            message: message.trim().to_string(),
            file: String::new(),
            line: None,
            excerpt: None,
        };
        if let Some(next) = lines.peek()
            && let Some(rest) = next.trim().strip_prefix("File \"")
        {
            if let Some((file, tail)) = rest.split_once('"') {
                d.file = file.to_string();
                d.line = tail
                    .split("line")
                    .nth(1)
                    .and_then(|n| n.trim().parse().ok());
            }
            lines.next();
            if let Some(excerpt) = lines.peek()
                && let Some(x) = excerpt.strip_prefix('#')
                && !x.starts_with("---")
            {
                let x = x.trim();
                if !x.is_empty() {
                    d.excerpt = Some(x.to_string());
                }
                lines.next();
            }
        }
        out.push(d);
    }
    out
}

/// The version bytes of an `.rxe` header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RxeVersion {
    /// Byte 14.
    pub major: u8,
    /// Byte 15 (nbc writes 6 for firmware 1.2x/1.3x, 5 for 1.0x).
    pub minor: u8,
}

/// Why bytes are not an NXT bytecode executable.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RxeError {
    /// Shorter than the 38-byte header.
    #[error("{len_bytes} bytes is shorter than the 38-byte .rxe header")]
    TooShort {
        /// Its length.
        len_bytes: usize,
    },
    /// Does not start with "MindstormsNXT\0".
    #[error("it does not start with \"MindstormsNXT\"")]
    BadMagic,
    /// A version the firmware refuses.
    #[error("file format version {major}.{minor} is not one the NXT firmware runs (0.4 to 1.x)")]
    BadVersion {
        /// Byte 14.
        major: u8,
        /// Byte 15.
        minor: u8,
    },
}

/// Checks the `.rxe` header: the "MindstormsNXT" magic with its NUL, then a version the 1.2x
/// firmware accepts (major ≤ 1, and minor ≥ 4 when major is 0).
pub fn check_rxe(bytes: &[u8]) -> Result<RxeVersion, RxeError> {
    if bytes.len() < 38 {
        return Err(RxeError::TooShort {
            len_bytes: bytes.len(),
        });
    }
    if &bytes[..14] != b"MindstormsNXT\0" {
        return Err(RxeError::BadMagic);
    }
    let (major, minor) = (bytes[14], bytes[15]);
    if major > 1 || (major == 0 && minor < 4) {
        return Err(RxeError::BadVersion { major, minor });
    }
    Ok(RxeVersion { major, minor })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_nbc_errors_with_lines() {
        let text = "# Error: Undefined Identifier y\nFile \"/tmp/a/program.nxc\" ; line 3\n#    x = y +\n#----------------------------------------------------------\n# Error: ';' expected\nFile \"/tmp/a/program.nxc\" ; line 4\n#    foo(;\n#----\n# Warning: unused\nFile \"NXCDefs.h\" ; line 10\n#----\n";
        let d = parse_diagnostics(text);
        assert_eq!(d.len(), 3);
        assert_eq!(d[0].line, Some(3));
        assert_eq!(d[0].message, "Undefined Identifier y");
        assert_eq!(d[0].excerpt.as_deref(), Some("x = y +"));
        assert_eq!(d[1].line, Some(4));
        assert_eq!(d[2].severity, "Warning");
        assert_eq!(d[2].excerpt, None);
    }

    #[test]
    fn checks_the_rxe_header() {
        let mut ok = b"MindstormsNXT\0\x00\x06".to_vec();
        ok.resize(40, 0);
        assert_eq!(check_rxe(&ok).unwrap(), RxeVersion { major: 0, minor: 6 });
        assert!(matches!(
            check_rxe(&ok[..20]),
            Err(RxeError::TooShort { .. })
        ));
        let mut bad = ok.clone();
        bad[0] = b'X';
        assert_eq!(check_rxe(&bad), Err(RxeError::BadMagic));
        let mut old = ok.clone();
        old[15] = 3;
        assert!(matches!(check_rxe(&old), Err(RxeError::BadVersion { .. })));
    }

    #[test]
    fn nbc_is_found_on_path_by_its_platform_name() {
        let a = tempfile::tempdir().unwrap();
        let b = tempfile::tempdir().unwrap();
        std::fs::write(b.path().join(NBC_FILE_NAME), b"").unwrap();
        let path = std::env::join_paths([a.path(), b.path()]).unwrap();
        assert_eq!(
            find_on_path(&path, NBC_FILE_NAME),
            Some(b.path().join(NBC_FILE_NAME))
        );
        assert_eq!(find_on_path(&path, "no-such-tool"), None);
        #[cfg(windows)]
        assert_eq!(NBC_FILE_NAME, "nbc.exe");
        #[cfg(not(windows))]
        assert_eq!(NBC_FILE_NAME, "nbc");
    }

    #[test]
    fn a_missing_configured_nbc_names_the_package() {
        let e = Nbc::locate("/nonexistent/nbc").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("apt-get install nbc"), "{msg}");
        assert!(msg.contains("/nonexistent/nbc"), "{msg}");
    }
}

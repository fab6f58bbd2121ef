//! NXC programs for the brick: generation from templates, the `nbc` compiler, and putting the
//! result on a brick safely.
//!
//! - [`literal`]: exact float literals and the exact 32-bit encoding of every constant.
//! - [`generate`]: the balancing programs (`seed`, `htway`, `servo`) and two small logging programs
//!   (`gyro_idle`, `motor_test`) from the templates under `data/nxc/`.
//! - [`nbc`]: finding and running `nbc`, its diagnostics with NXC line numbers, the `.rxe` header.
//! - [`upload`]: free-flash check, upload, byte-for-byte read-back, and running a logging program
//!   to completion and fetching its CSV.
//!
//! ```
//! use nxtbal::io::config::{Config, TemplateKind};
//! use nxtbal::nxc::generate::{balance_program, GainSource};
//!
//! let config = Config::seed();
//! let program = balance_program(
//!     TemplateKind::Seed,
//!     &[19800.0, 630.0],
//!     &GainSource::CommandLine,
//!     &config,
//!     "2024-01-01T00:00:00Z",
//! )
//! .unwrap();
//! assert!(program.source.contains("K1 = 19800.0;"));
//! ```

pub mod generate;
pub mod literal;
pub mod nbc;
pub mod upload;

/// The longest NXT file name, characters (a 20-byte field with its NUL).
pub const MAX_BRICK_NAME_LEN: usize = 19;

/// Why a name cannot be a file name on the brick, or `None` when it can: 1..=19 printable ASCII
/// characters, no spaces, wildcards or path characters.
pub fn brick_name_problem(name: &str) -> Option<&'static str> {
    if name.is_empty() {
        return Some("it is empty");
    }
    if name.len() > MAX_BRICK_NAME_LEN {
        return Some("it is longer than 19 characters (the extension counts)");
    }
    for b in name.bytes() {
        if !(0x21..0x7f).contains(&b) {
            return Some("it has a space, a control or a non-ASCII character");
        }
        if b"*?/\\:\"<>|".contains(&b) {
            return Some("it has a wildcard or path character (/ \\ : * ? \" < > |)");
        }
    }
    None
}

/// Whether `name` is a legal on-brick program name: a legal brick file name ending in `.rxe`.
pub fn valid_program_name(name: &str) -> bool {
    brick_name_problem(name).is_none() && name.to_ascii_lowercase().ends_with(".rxe")
}

/// Checks an on-brick program name, explaining the rule it breaks.
pub fn check_program_name(name: &str) -> Result<(), String> {
    if let Some(problem) = brick_name_problem(name) {
        return Err(format!(
            "{name:?} cannot be a program name on the NXT: {problem}"
        ));
    }
    if !name.to_ascii_lowercase().ends_with(".rxe") {
        return Err(format!(
            "{name:?} cannot be a program name on the NXT: it must end in .rxe"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn program_names_follow_the_nxt_rules() {
        assert!(valid_program_name("nxtbal.rxe"));
        assert!(valid_program_name("abcdefghijklmno.rxe")); // 19
        assert!(!valid_program_name("abcdefghijklmnop.rxe")); // 20
        assert!(!valid_program_name("a b.rxe"));
        assert!(!valid_program_name("../x.rxe"));
        assert!(!valid_program_name("x.txt"));
        assert!(!valid_program_name("é.rxe"));
        assert!(check_program_name("a/b.rxe").unwrap_err().contains("path"));
    }
}

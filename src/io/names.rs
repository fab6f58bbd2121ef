//! The NXT's rules for file names on the brick (programs, logs), checked by the config
//! (`deploy.program`) and by everything that puts a file on a brick.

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

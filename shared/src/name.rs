//! The one rule for names that become a file or directory name: `run.name`,
//! a sweep's name and its runs' names, segment ids.

/// The rule in words, for error messages.
pub const NAME_RULE: &str = "ASCII letters, digits, '.', '_' and '-', not starting with '.'";

/// Whether `c` may appear in a name: an ASCII letter or digit, `.`, `_`, `-`.
pub fn is_name_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || "._-".contains(c)
}

/// Whether `name` follows [`NAME_RULE`]: not empty, only [`is_name_char`]s,
/// not starting with `.` (so never `.`, `..` or a hidden file), and so never
/// a path separator.
pub fn is_name(name: &str) -> bool {
    !name.is_empty() && !name.starts_with('.') && name.chars().all(is_name_char)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_that_are_safe_file_names_pass() {
        for ok in ["walker-walk-seed0", "a", "A_1.b-2", "x.", "-x"] {
            assert!(is_name(ok), "{ok:?}");
        }
        for bad in ["", ".", "..", ".hidden", "a/b", "a b", "ä", "a\\b", "a\n"] {
            assert!(!is_name(bad), "{bad:?}");
        }
    }
}

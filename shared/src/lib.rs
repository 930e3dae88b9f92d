//! Types shared by mlrl's processes: file and wire formats and their validation,
//! the seeding rule, and the run configuration. No behaviour beyond layout and
//! validation lives here.

pub mod config;
pub mod logging;
pub mod name;
pub mod obs_norm;
pub mod policy_file;
pub mod rating_wire;
pub mod run_dir;
pub mod seeding;
pub mod segments_file;
pub mod trace;
pub mod utc;
pub mod wire;

/// An error in what the user gave us (a file, a flag, a config value): the CLI
/// prints it and exits with status 2. The message names the problem.
#[derive(Debug, Clone, PartialEq)]
pub struct InputError(pub String);

impl std::fmt::Display for InputError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for InputError {}

/// Shorthand for building an [`InputError`] with `format!` arguments.
#[macro_export]
macro_rules! input_error {
    ($($arg:tt)*) => { $crate::InputError(format!($($arg)*)) };
}

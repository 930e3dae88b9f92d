//! Finds the installed dm_control suite and reads its MJCF models and the
//! shared assets (`suite/common/*.xml`), as `dm_control.suite.common` does.

use crate::mujoco::{ModelSpec, Physics};
use std::path::{Path, PathBuf};

/// Where the dm_control suite could not be found or read.
#[derive(Debug)]
pub struct SuiteError(pub String);

impl std::fmt::Display for SuiteError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for SuiteError {}

/// The `dm_control/suite` folder: `$MLRL_DM_CONTROL_SUITE` if set, else the one
/// in the venv that scripts/setup.sh made (`$MLRL_VENV`, fixed at build time,
/// overridable at run time).
pub fn suite_dir() -> Result<PathBuf, SuiteError> {
    if let Ok(dir) = std::env::var("MLRL_DM_CONTROL_SUITE") {
        let dir = PathBuf::from(dir);
        return if dir.join("common/materials.xml").exists() {
            Ok(dir)
        } else {
            Err(SuiteError(format!(
                "MLRL_DM_CONTROL_SUITE={} is not dm_control's suite folder (no common/materials.xml)",
                dir.display()
            )))
        };
    }
    let venv = std::env::var("MLRL_VENV")
        .ok()
        .or(option_env!("MLRL_VENV").map(str::to_string))
        .ok_or_else(|| SuiteError("MLRL_VENV is not set: run scripts/setup.sh".into()))?;
    let lib = Path::new(&venv).join("lib");
    let entries = std::fs::read_dir(&lib).map_err(|e| {
        SuiteError(format!(
            "cannot read {}: {e}; run scripts/setup.sh",
            lib.display()
        ))
    })?;
    for entry in entries.flatten() {
        let dir = entry.path().join("site-packages/dm_control/suite");
        if dir.join("common/materials.xml").exists() {
            return Ok(dir);
        }
    }
    Err(SuiteError(format!(
        "no dm_control suite under {}/python*/site-packages; run scripts/setup.sh",
        lib.display()
    )))
}

/// Reads `suite/<file>` as text.
pub fn read_model(dir: &Path, file: &str) -> Result<String, String> {
    let path = dir.join(file);
    std::fs::read_to_string(&path).map_err(|e| format!("cannot read {}: {e}", path.display()))
}

/// `common.ASSETS`: the three shared include files, by the names the models use.
pub fn assets(dir: &Path) -> Result<Vec<(String, Vec<u8>)>, String> {
    ["materials.xml", "skybox.xml", "visual.xml"]
        .iter()
        .map(|f| {
            let path = dir.join("common").join(f);
            std::fs::read(&path)
                .map(|b| (format!("./common/{f}"), b))
                .map_err(|e| format!("cannot read {}: {e}", path.display()))
        })
        .collect()
}

/// Loads `suite/<file>` with the common assets.
pub fn load(dir: &Path, file: &str) -> Result<Physics, String> {
    Physics::from_xml(&read_model(dir, file)?, &assets(dir)?)
}

/// Loads `suite/<file>` with the common assets, applying `edit` to the parsed
/// model before it compiles (the Python task's edits to its MJCF).
pub fn load_edited(
    dir: &Path,
    file: &str,
    edit: impl FnOnce(&mut ModelSpec) -> Result<(), String>,
) -> Result<Physics, String> {
    let mut spec = ModelSpec::parse(&read_model(dir, file)?, &assets(dir)?)?;
    edit(&mut spec).map_err(|e| format!("editing {file}: {e}"))?;
    spec.compile()
}

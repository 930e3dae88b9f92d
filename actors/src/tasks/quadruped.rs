//! Not implemented yet.
use super::Task;
use crate::mujoco::Physics;
use std::path::Path;

pub fn walk(_dir: &Path) -> Result<(Physics, Box<dyn Task>), String> {
    Err("not implemented yet".into())
}

//! Sets rpaths to .deps/mujoco/lib (the actors crate links libmujoco) and to
//! libtorch's lib/ (the integration tests link the learner crate; the `mlrl`
//! binary itself does not link libtorch), so `target/*/mlrl` and the tests
//! start without LD_LIBRARY_PATH. The rpaths are absolute paths of this
//! checkout: an installed `mlrl` needs the checkout's `.deps/` to stay.
//!
//! Also sets `MLRL_VERSION` for `mlrl --version`: the crate's version and
//! those of MuJoCo (the venv's `mujoco` wheel), libtorch (the venv's `torch`,
//! which LIBTORCH points at) and iceoryx2 (Cargo.lock) the build used.
use std::path::{Path, PathBuf};

fn main() {
    for var in ["MLRL_MUJOCO_DIR", "LIBTORCH"] {
        if let Ok(dir) = std::env::var(var) {
            println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}/lib");
        }
        println!("cargo:rerun-if-env-changed={var}");
    }
    println!("cargo:rerun-if-env-changed=MLRL_VENV");
    let venv = std::env::var_os("MLRL_VENV").map(PathBuf::from);
    let wheel = |name: &str| {
        venv.as_deref()
            .and_then(|v| wheel_version(v, name))
            .unwrap_or_else(|| "unknown".into())
    };
    let (mujoco, torch) = (wheel("mujoco"), wheel("torch"));
    // The workspace's Cargo.lock: in the package's folder (the root package)
    // or the one above (mlrl-raters, which shares this script). Only a file
    // that exists is watched: a missing one would rerun the script, and
    // rebuild the crate, on every build.
    let root = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets it"));
    let lock = [root.join("Cargo.lock"), root.join("../Cargo.lock")]
        .into_iter()
        .find(|p| p.is_file());
    if let Some(lock) = &lock {
        println!("cargo:rerun-if-changed={}", lock.display());
    }
    let iceoryx2 = lock
        .and_then(|lock| std::fs::read_to_string(lock).ok())
        .and_then(|text| locked_version(&text, "iceoryx2"))
        .unwrap_or_else(|| "unknown".into());
    println!(
        "cargo:rustc-env=MLRL_VERSION={} (MuJoCo {mujoco}, libtorch {torch}, iceoryx2 {iceoryx2})",
        std::env::var("CARGO_PKG_VERSION").expect("cargo sets it")
    );
}

/// The version of the wheel `name` installed in the venv, from its
/// `lib/python3.*/site-packages/<name>-<version>.dist-info` folder.
fn wheel_version(venv: &Path, name: &str) -> Option<String> {
    let lib = venv.join("lib");
    for python in std::fs::read_dir(&lib).ok()?.flatten() {
        let site = python.path().join("site-packages");
        let Ok(entries) = std::fs::read_dir(&site) else {
            continue;
        };
        for entry in entries.flatten() {
            let file = entry.file_name();
            let file = file.to_string_lossy();
            let Some(rest) = file.strip_prefix(&format!("{name}-")) else {
                continue;
            };
            if let Some(version) = rest.strip_suffix(".dist-info") {
                println!("cargo:rerun-if-changed={}", entry.path().display());
                return Some(version.to_string());
            }
        }
    }
    None
}

/// The version Cargo.lock pins for the package `name`.
fn locked_version(lock: &str, name: &str) -> Option<String> {
    let mut lines = lock.lines();
    while let Some(line) = lines.next() {
        if line.trim() == format!("name = \"{name}\"") {
            let version = lines.next()?.trim().strip_prefix("version = \"")?;
            return Some(version.trim_end_matches('"').to_string());
        }
    }
    None
}

//! What an installed `mlrl` needs to say about itself:
//!
//! - `mlrl --version`: mlrl's version and those of MuJoCo, libtorch and
//!   iceoryx2 it was built with, checked against what the venv's python and
//!   Cargo.lock say;
//! - an `mlrl` alone in its folder (as `cargo install --path .` leaves it)
//!   names each missing binary and the `cargo install` that brings it.

mod common;

use common::{mlrl, python, scratch};
use std::process::Command;

fn pip_version(package: &str) -> String {
    let out = std::process::Command::new(python())
        .args([
            "-c",
            &format!("import importlib.metadata as m; print(m.version('{package}'))"),
        ])
        .output()
        .expect("start python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap().trim().to_string()
}

#[test]
fn version_names_mujoco_libtorch_and_iceoryx2() {
    let lock = std::fs::read_to_string(common::repo().join("Cargo.lock")).unwrap();
    let lock: toml::Value = toml::from_str(&lock).unwrap();
    let iceoryx2 = lock["package"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"].as_str() == Some("iceoryx2"))
        .expect("iceoryx2 in Cargo.lock")["version"]
        .as_str()
        .unwrap()
        .to_string();
    let want = format!(
        "mlrl {} (MuJoCo {}, libtorch {}, iceoryx2 {iceoryx2})",
        env!("CARGO_PKG_VERSION"),
        pip_version("mujoco"),
        pip_version("torch"),
    );
    assert!(!want.contains("unknown"), "{want}");
    for flag in ["--version", "-V"] {
        let out = mlrl(&[flag]);
        assert!(out.status.success());
        assert_eq!(
            String::from_utf8(out.stdout).unwrap().trim(),
            want,
            "{flag}"
        );
    }
}

#[test]
fn an_mlrl_alone_names_the_binaries_it_misses_and_how_to_install_them() {
    let dir = scratch("install-alone");
    let exe = dir.join("mlrl");
    std::fs::copy(env!("CARGO_BIN_EXE_mlrl"), &exe).unwrap();
    let config = common::repo().join("configs/cartpole-balance.toml");
    let train = || {
        Command::new(&exe)
            .args(["train", "--config"])
            .arg(&config)
            .args(["--set", "run.algorithm=ppo", "--runs"])
            .arg(dir.join("runs"))
            .env_remove("MLRL_ACTOR_BIN")
            .output()
            .unwrap()
    };
    let check = |out: std::process::Output, name: &str, member: &str| {
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert_eq!(out.status.code(), Some(1), "{err}");
        assert!(err.contains(&format!("{name} is missing")), "{err}");
        let install = format!("`cargo install --locked --path {member}`");
        assert!(err.contains(&install), "{err}");
        assert!(err.contains(&dir.join(name).display().to_string()), "{err}");
    };
    check(train(), "mlrl-learner", "learner");
    // With a learner beside it, the actor it would start is missing.
    std::fs::write(dir.join("mlrl-learner"), "").unwrap();
    check(train(), "mlrl-actor", "actors");
    let rater = Command::new(&exe)
        .args(["rater", "web", "--segments", "x.jsonl"])
        .output()
        .unwrap();
    check(rater, "mlrl-rater", "raters");
}

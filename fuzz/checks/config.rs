//! Run configs: `Config::load` of any TOML text with `--set KEY=VALUE`
//! overrides. The input is the file's text, then optionally a NUL byte and
//! NUL-separated overrides. The file lies next to a copy of
//! `configs/base.toml`, so `base = "base.toml"` inherits as in the repo.
//! A config that loads must come back equal from its `to_toml_string`.

use mlrl_shared::config::Config;
use std::path::PathBuf;
use std::sync::OnceLock;

fn dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        // The regression test's scratch folder under target/, else /tmp.
        let tmp = option_env!("CARGO_TARGET_TMPDIR").map_or_else(std::env::temp_dir, PathBuf::from);
        let d = tmp.join(format!("mlrl-fuzz-config-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("base.toml"), include_str!("../../configs/base.toml")).unwrap();
        d
    })
}

/// Panics on a finding.
pub fn check(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let mut parts = text.split('\0');
    let file = parts.next().unwrap_or("");
    let overrides: Vec<String> = parts.map(String::from).collect();
    let path = dir().join("c.toml");
    std::fs::write(&path, file).unwrap();
    let Ok(config) = Config::load(&path, &overrides) else {
        return;
    };
    let again = dir().join("again.toml");
    std::fs::write(&again, config.to_toml_string()).unwrap();
    let back = Config::load(&again, &[]).expect("a loaded config's TOML loads");
    assert_eq!(back, config, "a loaded config's TOML loads equal");
}

//! From a sweep file to its runs, and the sweep directory that holds them.
//!
//! ```text
//! SWEEP_DIR/
//!   manifest.json        every planned run: index, name, dir, axis values
//!   sweep.toml           a copy of the sweep file (the last one expanded here)
//!   runs/<name>/         one run directory each (mlrl_shared::run_dir)
//!   sweep.sbatch         the slurm executor's job-array script
//!   slurm/%A_%a.log      the array tasks' output
//! ```
//!
//! [`plan`] loads every point's config (`base` with `[set]`, then the point's
//! values, then `run.name`). [`prepare`] writes the directory, or, if it holds
//! an earlier expansion, checks that every run is the same: a sweep file whose
//! change would alter, add or drop a run is refused (exit 2), so results of two
//! different grids never mix and nothing finished is deleted. Changes that
//! alter no run (comments, `[slurm]`, `[local]`) are fine.

use super::some;
use super::spec::{fill_template, name_collision, template_text, toml_text, Spec};
use anyhow::Context;
use mlrl_shared::config::Config;
use mlrl_shared::run_dir::{self, Manifest, ManifestRun, RunDir, MANIFEST};
use mlrl_shared::{input_error, InputError};
use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::path::{Path, PathBuf};

/// The copy of the sweep file in the sweep directory.
pub const SWEEP_COPY: &str = "sweep.toml";
/// Where the run directories go in the sweep directory.
pub const RUNS: &str = "runs";

/// One point of the grid with its resolved config.
#[derive(Debug, Clone)]
pub struct PlannedRun {
    pub run: ManifestRun,
    pub config: Config,
}

/// Every point's run: name, axis values and config, in grid order. Errors
/// name the file, the run and the key.
pub fn plan(spec: &Spec) -> Result<Vec<PlannedRun>, InputError> {
    let file = spec.path.display();
    let folder = spec.path.parent().unwrap_or(Path::new(""));
    let mut runs = Vec::with_capacity(spec.len());
    for index in 0..spec.len() {
        let values = spec.point(index);
        let name = spec.run_name(&values);
        let point: Vec<(String, String)> = spec
            .axes
            .iter()
            .zip(&values)
            .map(|(a, v)| (a.key.clone(), toml_text(v)))
            .collect();
        let described = describe(&point);
        let lookup = |key: &str| {
            let from_axes = spec.axes.iter().zip(&values).find(|(a, _)| a.key == key);
            from_axes.map(|(_, v)| template_text(v)).or_else(|| {
                spec.set
                    .iter()
                    .find(|(k, _)| k == key)
                    .map(|(_, v)| template_text(v))
            })
        };
        let base = fill_template(&spec.base, lookup)
            .map_err(|m| input_error!("{file}: base = {:?}: {m}", spec.base))?;
        let overrides: Vec<String> = spec
            .set
            .iter()
            .map(|(k, v)| format!("{k}={}", toml_text(v)))
            .chain(point.iter().map(|(k, v)| format!("{k}={v}")))
            .chain([format!(
                "run.name={}",
                toml_text(&toml::Value::String(name.clone()))
            )])
            .collect();
        let config = Config::load(folder.join(&base), &overrides)
            .map_err(|e| input_error!("{file}: run {index} `{name}` ({described}): {e}"))?;
        runs.push(PlannedRun {
            run: ManifestRun {
                index,
                dir: format!("{RUNS}/{name}"),
                name,
                point,
            },
            config,
        });
    }
    let names: Vec<String> = runs.iter().map(|r| r.run.name.clone()).collect();
    if let Some((i, j, name)) = name_collision(&names) {
        return Err(input_error!(
            "{file}: runs {i} ({}) and {j} ({}) both get the name `{name}`: give the axes values \
             that name apart (names keep only ASCII letters, digits, '.', '_' and '-')",
            describe(&runs[i].run.point),
            describe(&runs[j].run.point)
        ));
    }
    Ok(runs)
}

/// `run.task = "walker-walk", run.seed = 3`.
pub fn describe(point: &[(String, String)]) -> String {
    if point.is_empty() {
        return "no axes".into();
    }
    let parts: Vec<String> = point.iter().map(|(k, v)| format!("{k} = {v}")).collect();
    parts.join(", ")
}

/// The manifest these runs make.
pub fn manifest(spec: &Spec, runs: &[PlannedRun]) -> Manifest {
    Manifest {
        sweep: spec.name.clone(),
        source: spec.path.display().to_string(),
        runs: runs.iter().map(|r| r.run.clone()).collect(),
    }
}

/// Checks that `sweep_dir` holds nothing that contradicts `runs` (planned
/// from the sweep file `source`): an earlier manifest with other runs, a run
/// directory whose config differs, a run directory this sweep does not plan.
/// Writes nothing.
pub fn verify(sweep_dir: &Path, source: &Path, runs: &[PlannedRun]) -> anyhow::Result<()> {
    let mut problems = Vec::new();
    let planned: HashMap<&str, &PlannedRun> =
        runs.iter().map(|r| (r.run.name.as_str(), r)).collect();

    if sweep_dir.join(MANIFEST).exists() {
        let old = Manifest::read(sweep_dir)?;
        let old_runs: HashMap<&str, &ManifestRun> =
            old.runs.iter().map(|r| (r.name.as_str(), r)).collect();
        let added: Vec<&str> = runs
            .iter()
            .map(|r| r.run.name.as_str())
            .filter(|n| !old_runs.contains_key(n))
            .collect();
        let dropped: Vec<&str> = old
            .runs
            .iter()
            .map(|r| r.name.as_str())
            .filter(|n| !planned.contains_key(n))
            .collect();
        if !added.is_empty() {
            problems.push(format!("{} runs added ({})", added.len(), some(&added)));
        }
        if !dropped.is_empty() {
            problems.push(format!(
                "{} runs dropped ({})",
                dropped.len(),
                some(&dropped)
            ));
        }
        let moved: Vec<&str> = runs
            .iter()
            .filter(|r| {
                old_runs
                    .get(r.run.name.as_str())
                    .is_some_and(|o| **o != r.run)
            })
            .map(|r| r.run.name.as_str())
            .collect();
        if added.is_empty() && dropped.is_empty() && !moved.is_empty() {
            problems.push(format!(
                "{} runs at other indices or with other axis values ({})",
                moved.len(),
                some(&moved)
            ));
        }
    }

    let runs_dir = sweep_dir.join(RUNS);
    let mut stray = Vec::new();
    if runs_dir.is_dir() {
        let entries =
            fs::read_dir(&runs_dir).with_context(|| format!("reading {}", runs_dir.display()))?;
        for entry in entries {
            let name = entry?.file_name().to_string_lossy().into_owned();
            if !planned.contains_key(name.as_str()) && !name.starts_with('.') {
                stray.push(name);
            }
        }
    }
    stray.sort();
    if !stray.is_empty() {
        let stray: Vec<&str> = stray.iter().map(String::as_str).collect();
        problems.push(format!(
            "{} run directories in {} that this sweep does not plan ({})",
            stray.len(),
            runs_dir.display(),
            some(&stray)
        ));
    }

    let mut changed = Vec::new();
    for r in runs {
        let path = sweep_dir.join(&r.run.dir).join(run_dir::CONFIG);
        if !path.exists() {
            continue;
        }
        match Config::load(&path, &[]) {
            Ok(old) if old == r.config => {}
            Ok(old) => changed.push(format!("{} ({})", r.run.name, differences(&old, &r.config))),
            Err(e) => changed.push(format!("{} ({e})", r.run.name)),
        }
    }
    if !changed.is_empty() {
        let shown: Vec<&str> = changed.iter().map(String::as_str).collect();
        problems.push(format!(
            "{} runs whose config.toml differs: {}",
            changed.len(),
            some(&shown)
        ));
    }

    if problems.is_empty() {
        return Ok(());
    }
    Err(input_error!(
        "{} was expanded from a sweep file other than {} as it is now: {}. Refusing to mix two \
         grids' results: expand into another --dir (or move that directory away)",
        sweep_dir.display(),
        source.display(),
        problems.join("; ")
    )
    .into())
}

/// Writes the sweep directory for `runs` after [`verify`]: the run
/// directories with their config.toml (existing ones are left alone), the
/// copy of the sweep file and the manifest (last, atomically).
pub fn prepare(sweep_dir: &Path, spec: &Spec, runs: &[PlannedRun]) -> anyhow::Result<Manifest> {
    verify(sweep_dir, &spec.path, runs)?;
    for r in runs {
        let run = RunDir::new(sweep_dir.join(&r.run.dir));
        let path = run.file(run_dir::CONFIG);
        if path.exists() {
            continue;
        }
        fs::create_dir_all(&run.path)
            .with_context(|| format!("creating {}", run.path.display()))?;
        run_dir::write_atomic(&path, r.config.to_toml_string().as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let copy = sweep_dir.join(SWEEP_COPY);
    let same_file = match (spec.path.canonicalize(), copy.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if !same_file {
        let text =
            fs::read(&spec.path).with_context(|| format!("reading {}", spec.path.display()))?;
        run_dir::write_atomic(&copy, &text)
            .with_context(|| format!("writing {}", copy.display()))?;
    }
    let manifest = manifest(spec, runs);
    manifest
        .write(sweep_dir)
        .with_context(|| format!("writing {}", sweep_dir.join(MANIFEST).display()))?;
    Ok(manifest)
}

/// The absolute form of a path (without resolving links), for scripts that
/// run elsewhere.
pub fn absolute(path: &Path) -> anyhow::Result<PathBuf> {
    if path.is_absolute() {
        return Ok(path.to_path_buf());
    }
    Ok(std::env::current_dir()?.join(path))
}

/// The keys whose values differ between two configs, `key: old → new`.
/// The keys where `old` and `new` differ, `key: old → new`, comma-separated.
pub(crate) fn differences(old: &Config, new: &Config) -> String {
    let (old, new) = (leaves(old), leaves(new));
    let mut keys: Vec<&String> = old.keys().chain(new.keys()).collect();
    keys.sort();
    keys.dedup();
    let absent = "(absent)".to_string();
    let diffs: Vec<String> = keys
        .into_iter()
        .filter(|k| old.get(*k) != new.get(*k))
        .map(|k| {
            let (o, n) = (old.get(k).unwrap_or(&absent), new.get(k).unwrap_or(&absent));
            format!("{k}: {o} → {n}")
        })
        .collect();
    diffs.join(", ")
}

/// A config's values by dotted key, as TOML text.
fn leaves(config: &Config) -> BTreeMap<String, String> {
    fn walk(prefix: &str, value: &toml::Value, out: &mut BTreeMap<String, String>) {
        match value {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&key, v, out);
                }
            }
            other => {
                out.insert(prefix.to_string(), other.to_string());
            }
        }
    }
    let tree = toml::Value::Table(
        toml::from_str(&config.to_toml_string()).expect("a config's TOML parses"),
    );
    let mut out = BTreeMap::new();
    walk("", &tree, &mut out);
    out
}

#[cfg(test)]
#[path = "plan_tests.rs"]
mod tests;

//! The sweep file: a base config, fixed overrides and the axes to cross.
//!
//! ```toml
//! name = "quick"                  # the sweep's name (default directory runs/<name>)
//! base = "../{run.task}.toml"     # relative to this file; {key} takes the point's value
//! [set]                           # overrides for every run (the keys of --set)
//! "run.total_steps" = 200_000
//! [axes]                          # crossed in this order, the last varying fastest
//! "run.task" = ["cartpole-balance", "walker-walk"]
//! "rating.classes" = [3, 4, 5, 6]
//! "run.seed" = { from = 0, to = 2 }   # inclusive: 0, 1, 2
//! [slurm]                         # the slurm executor's resources (all optional)
//! [local]                         # the local executor (jobs = 1)
//! ```
//!
//! Keys in `[set]` and `[axes]` are config paths, quoted (`"run.seed"`) or as
//! TOML tables (`[axes.run] seed = [0, 1]`). Every key and value is checked
//! against the config schema here; ranges are checked when each point's config
//! loads (`plan.rs`). This module reads and checks the file and enumerates the
//! grid's points and their names; it reads no config file.

use mlrl_shared::config::override_tree;
use mlrl_shared::name::{is_name, is_name_char, NAME_RULE};
use mlrl_shared::{input_error, InputError};
use serde::de::{self, Deserializer, MapAccess, SeqAccess, Visitor};
use serde::Deserialize;
use std::fmt;
use std::path::{Path, PathBuf};
use toml::Value;

/// A sweep file, read and checked.
#[derive(Debug, Clone, PartialEq)]
pub struct Spec {
    /// The file, as given.
    pub path: PathBuf,
    pub name: String,
    /// The base config's path template, relative to the file's folder.
    pub base: String,
    /// `[set]`: key (dotted config path) and value, in file order.
    pub set: Vec<(String, Value)>,
    /// `[axes]`, in file order.
    pub axes: Vec<Axis>,
    pub slurm: SlurmSettings,
    pub local: LocalSettings,
}

/// One axis of the grid: a config key and the values it takes.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    pub key: String,
    pub values: Vec<Value>,
}

/// `[slurm]`: resources of each array task. Absent fields: see `slurm.rs`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlurmSettings {
    pub partition: Option<String>,
    /// Default: the largest `actors.processes` of the runs to submit.
    pub cpus_per_task: Option<u32>,
    pub mem: Option<String>,
    pub time: Option<String>,
    /// Array tasks running at once (`--array=...%N`); default: no limit.
    pub max_parallel: Option<u32>,
    /// Default: `mlrl-<name>`.
    pub job_name: Option<String>,
    /// Further `#SBATCH` options, one per entry, e.g. `"--account=x"`.
    #[serde(default)]
    pub extra: Vec<String>,
}

/// `[local]`: the local executor.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LocalSettings {
    /// Runs at once; `--jobs` overrides it; default 1.
    pub jobs: Option<usize>,
}

/// The file as written, before flattening and checks.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSpec {
    name: String,
    base: String,
    #[serde(default)]
    set: Node,
    #[serde(default)]
    axes: Node,
    #[serde(default)]
    slurm: SlurmSettings,
    #[serde(default)]
    local: LocalSettings,
}

/// A TOML value whose tables keep their keys in file order (toml's own
/// `Value` sorts them, and the order of `[axes]` is the order of the grid).
#[derive(Debug, Clone, PartialEq)]
enum Node {
    Leaf(Value),
    Table(Vec<(String, Node)>),
}

impl Default for Node {
    fn default() -> Self {
        Node::Table(Vec::new())
    }
}

impl Spec {
    /// Reads and checks a sweep file.
    pub fn load(path: &Path) -> Result<Spec, InputError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| input_error!("cannot read sweep file {}: {e}", path.display()))?;
        Spec::parse(&text, path)
    }

    /// Checks the text of a sweep file; `path` names it in errors and anchors `base`.
    pub fn parse(text: &str, path: &Path) -> Result<Spec, InputError> {
        let file = path.display();
        let raw: RawSpec =
            mlrl_shared::config::from_toml(text).map_err(|e| input_error!("{file}: {e}"))?;
        let err = |msg: String| input_error!("{file}: {msg}");
        check_name("name", &raw.name).map_err(err)?;
        if raw.base.trim().is_empty() {
            return Err(err("base = \"\": expected the path of a config file".into()));
        }

        let mut set = Vec::new();
        flatten(raw.set, "", &mut set).map_err(|m| err(format!("[set] {m}")))?;
        let set: Vec<(String, Value)> = set
            .into_iter()
            .map(|(key, node)| match node {
                Node::Leaf(v) => Ok((key, v)),
                Node::Table(_) => Err(err(format!("[set] {key:?}: expected a value, not a table"))),
            })
            .collect::<Result<_, _>>()?;
        for (key, value) in &set {
            check_key_value(key, value).map_err(|m| err(format!("[set] {m}")))?;
        }

        let mut flat = Vec::new();
        flatten(raw.axes, "", &mut flat).map_err(|m| err(format!("[axes] {m}")))?;
        let mut axes = Vec::new();
        for (key, node) in flat {
            let axis = axis(key, node).map_err(|m| err(format!("[axes] {m}")))?;
            if set.iter().any(|(k, _)| *k == axis.key) {
                return Err(err(format!(
                    "{:?} is both in [set] and in [axes]: keep one",
                    axis.key
                )));
            }
            axes.push(axis);
        }

        for (field, v) in [
            ("partition", &raw.slurm.partition),
            ("mem", &raw.slurm.mem),
            ("time", &raw.slurm.time),
            ("job_name", &raw.slurm.job_name),
        ] {
            if let Some(v) = v {
                check_script_word(v).map_err(|m| err(format!("slurm.{field} = {v:?}: {m}")))?;
            }
        }
        for (field, v) in [
            ("cpus_per_task", raw.slurm.cpus_per_task),
            ("max_parallel", raw.slurm.max_parallel),
        ] {
            if v == Some(0) {
                return Err(err(format!("slurm.{field} = 0: expected an integer ≥ 1")));
            }
        }
        for (i, line) in raw.slurm.extra.iter().enumerate() {
            let ok = line.starts_with('-') && check_script_word(line).is_ok();
            if !ok {
                return Err(err(format!(
                    "slurm.extra[{i}] = {line:?}: expected one sbatch option on one line, e.g. \"--account=x\""
                )));
            }
        }
        if raw.local.jobs == Some(0) {
            return Err(err("local.jobs = 0: expected an integer ≥ 1".into()));
        }

        Ok(Spec {
            path: path.to_path_buf(),
            name: raw.name,
            base: raw.base,
            set,
            axes,
            slurm: raw.slurm,
            local: raw.local,
        })
    }

    /// The number of points: the product of the axes' lengths.
    pub fn len(&self) -> usize {
        self.axes.iter().map(|a| a.values.len()).product()
    }

    /// The axis values of point `index` (0-based; the last axis varies fastest),
    /// one per axis in axis order.
    pub fn point(&self, mut index: usize) -> Vec<&Value> {
        let mut values = vec![None; self.axes.len()];
        for (slot, axis) in values.iter_mut().zip(&self.axes).rev() {
            let n = axis.values.len();
            *slot = Some(&axis.values[index % n]);
            index /= n;
        }
        values.into_iter().map(|v| v.expect("filled")).collect()
    }

    /// The run name of a point: one part per axis joined by `_`, e.g.
    /// `walker-walk_n4_rbrl-kl_s3` (see [`name_part`]); the sweep's name if
    /// there are no axes.
    pub fn run_name(&self, point: &[&Value]) -> String {
        if self.axes.is_empty() {
            return self.name.clone();
        }
        let parts: Vec<String> = self
            .axes
            .iter()
            .zip(point)
            .map(|(axis, value)| name_part(&axis.key, self.label(&axis.key), value))
            .collect();
        parts.join("_")
    }

    /// An axis's label in generic name parts: the key's last part, or the
    /// whole key if another axis ends in the same part.
    fn label<'a>(&self, key: &'a str) -> &'a str {
        let last = key.rsplit('.').next().unwrap_or(key);
        let shared = self
            .axes
            .iter()
            .filter(|a| a.key.rsplit('.').next() == Some(last))
            .count();
        if shared > 1 {
            key
        } else {
            last
        }
    }
}

/// One part of a run name: the task and the algorithm as they are, `n<classes>`,
/// `s<seed>`; for any other key, `<label>-<value>` (`clip_range-0.2`, lists as
/// `64x64`). Characters a run name may not hold become `-`.
pub fn name_part(key: &str, label: &str, value: &Value) -> String {
    let word = value_word(value);
    let part = match key {
        "run.task" | "run.algorithm" => word,
        "rating.classes" => format!("n{word}"),
        "run.seed" => format!("s{word}"),
        _ => format!("{label}-{word}"),
    };
    part.chars()
        .map(|c| if is_name_char(c) { c } else { '-' })
        .collect()
}

/// A value as a word: strings without quotes, lists joined by `x`.
fn value_word(value: &Value) -> String {
    match value {
        Value::String(s) => s.clone(),
        Value::Array(items) => items.iter().map(value_word).collect::<Vec<_>>().join("x"),
        other => toml_text(other),
    }
}

/// A value as TOML text, as `--set` reads it: `3`, `0.2`, `"walker-walk"`, `[64, 64]`.
pub fn toml_text(value: &Value) -> String {
    value.to_string()
}

/// A value as it goes into a path template: strings without quotes.
pub fn template_text(value: &Value) -> String {
    match value {
        Value::String(s) => s.clone(),
        other => toml_text(other),
    }
}

/// Fills `{key}` placeholders in `template` with `lookup(key)`.
pub fn fill_template(
    template: &str,
    lookup: impl Fn(&str) -> Option<String>,
) -> Result<String, String> {
    let mut out = String::new();
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let Some(close) = rest[open..].find('}') else {
            return Err(format!("an unclosed {{ in {template:?}"));
        };
        let key = &rest[open + 1..open + close];
        let Some(value) = lookup(key) else {
            return Err(format!(
                "{{{key}}} in {template:?} is neither an axis nor a key in [set]"
            ));
        };
        out.push_str(&value);
        rest = &rest[open + close + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// The sweep's name names its directory: the rule of `run.name`.
fn check_name(field: &str, name: &str) -> Result<(), String> {
    if is_name(name) {
        Ok(())
    } else {
        Err(format!(
            "{field} = {name:?}: expected {NAME_RULE} (it names the sweep's directory)"
        ))
    }
}

/// What goes into one `#SBATCH` line: non-empty, one line.
fn check_script_word(s: &str) -> Result<(), String> {
    if s.trim().is_empty() || s.contains(['\n', '\r']) {
        Err("expected a non-empty value on one line".into())
    } else {
        Ok(())
    }
}

/// Flattens nested tables into dotted keys, in file order. A table
/// `{ from = .., to = .. }` is a range and stays a table (a leaf here).
fn flatten(node: Node, prefix: &str, out: &mut Vec<(String, Node)>) -> Result<(), String> {
    let Node::Table(entries) = node else {
        unreachable!("flatten starts at a table");
    };
    for (key, child) in entries {
        let path = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}.{key}")
        };
        if path.split('.').any(|p| p.trim().is_empty()) {
            return Err(format!(
                "{path:?}: a key with an empty part; expected a dotted config path such as \"run.seed\""
            ));
        }
        if out.iter().any(|(k, _)| *k == path) {
            return Err(format!("{path:?} is given twice"));
        }
        match child {
            Node::Table(ref t) if !is_range(t) => flatten(child, &path, out)?,
            leaf => out.push((path, leaf)),
        }
    }
    Ok(())
}

fn is_range(entries: &[(String, Node)]) -> bool {
    let mut keys: Vec<&str> = entries.iter().map(|(k, _)| k.as_str()).collect();
    keys.sort_unstable();
    keys == ["from", "to"]
}

/// An axis from its flattened entry: a non-empty list of distinct values, or
/// `{ from = A, to = B }` (integers A ≤ B, inclusive), each value checked.
fn axis(key: String, node: Node) -> Result<Axis, String> {
    let expected = "expected a list of values, e.g. [0, 1, 2], or a range { from = 0, to = 9 }";
    let values = match node {
        Node::Leaf(Value::Array(values)) => values,
        Node::Leaf(other) => return Err(format!("{key:?} = {other}: {expected}")),
        Node::Table(entries) => {
            let get = |name: &str| match entries.iter().find(|(k, _)| k == name) {
                Some((_, Node::Leaf(Value::Integer(i)))) => Ok(*i),
                _ => Err(format!(
                    "{key:?}: {name} must be an integer in a range {{ from = A, to = B }}"
                )),
            };
            let (from, to) = (get("from")?, get("to")?);
            if from > to || to - from >= 1_000_000 {
                return Err(format!(
                    "{key:?} = {{ from = {from}, to = {to} }}: expected from ≤ to (both included), at most 1,000,000 values"
                ));
            }
            (from..=to).map(Value::Integer).collect()
        }
    };
    if values.is_empty() {
        return Err(format!("{key:?} = []: an empty axis; {expected}"));
    }
    for (i, v) in values.iter().enumerate() {
        if values[..i].contains(v) {
            return Err(format!("{key:?}: the value {v} is listed twice"));
        }
        check_key_value(&key, v)?;
    }
    Ok(Axis { key, values })
}

/// Checks one override against the config schema (unknown key, wrong type).
/// `run.name` is refused: the sweep names each run.
fn check_key_value(key: &str, value: &Value) -> Result<(), String> {
    if key == "run.name" {
        return Err(format!(
            "{key:?}: the sweep names each run from its axis values; remove it"
        ));
    }
    override_tree(key, value.clone())
        .map(|_| ())
        .map_err(|e| format!("{key:?} = {value}: {e}"))
}

// Deserialising a `Node`: like toml's `Value`, with tables as ordered lists.

impl<'de> Deserialize<'de> for Node {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Node, D::Error> {
        d.deserialize_any(NodeVisitor)
    }
}

struct NodeVisitor;

impl<'de> Visitor<'de> for NodeVisitor {
    type Value = Node;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a TOML value")
    }

    fn visit_bool<E>(self, v: bool) -> Result<Node, E> {
        Ok(Node::Leaf(Value::Boolean(v)))
    }

    fn visit_i64<E>(self, v: i64) -> Result<Node, E> {
        Ok(Node::Leaf(Value::Integer(v)))
    }

    fn visit_u64<E: de::Error>(self, v: u64) -> Result<Node, E> {
        i64::try_from(v)
            .map(|v| Node::Leaf(Value::Integer(v)))
            .map_err(|_| E::custom(format!("{v} is out of range")))
    }

    fn visit_f64<E>(self, v: f64) -> Result<Node, E> {
        Ok(Node::Leaf(Value::Float(v)))
    }

    fn visit_str<E>(self, v: &str) -> Result<Node, E> {
        Ok(Node::Leaf(Value::String(v.to_string())))
    }

    fn visit_string<E>(self, v: String) -> Result<Node, E> {
        Ok(Node::Leaf(Value::String(v)))
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Node, A::Error> {
        let mut items = Vec::new();
        while let Some(v) = seq.next_element::<Value>()? {
            items.push(v);
        }
        Ok(Node::Leaf(Value::Array(items)))
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Node, A::Error> {
        let mut entries = Vec::new();
        while let Some((key, value)) = map.next_entry::<String, Node>()? {
            entries.push((key, value));
        }
        Ok(Node::Table(entries))
    }
}

/// Axis values that collide after naming: `(first index, second index, name)`.
pub fn name_collision(names: &[String]) -> Option<(usize, usize, &str)> {
    let mut seen = std::collections::HashMap::new();
    for (i, name) in names.iter().enumerate() {
        if let Some(&j) = seen.get(name.as_str()) {
            return Some((j, i, name.as_str()));
        }
        seen.insert(name.as_str(), i);
    }
    None
}

#[cfg(test)]
#[path = "spec_tests.rs"]
mod tests;

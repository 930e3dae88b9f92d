//! `quadruped-walk` (dm_control/suite/quadruped.py: `walk`, the `Move` task with
//! `desired_speed=_WALK_SPEED`, on `make_model(floor_size=_DEFAULT_TIME_LIMIT *
//! _WALK_SPEED)`: no terrain, no rangefinders, no walls and ball).
//!
//! dm_control edits the model with lxml; there is no XML crate here, so
//! [`make_model`] does the same edits on the text with the small scanner in
//! [`xml`]: set the floor's size, remove the four walls, the ball body, the
//! target site, the terrain geom and every `<rangefinder>` sensor.

use super::{suite, ObsKey, Task, TaskRng};
use crate::mujoco::{Obj, Physics, JNT_HINGE};
use crate::rewards::{tolerance, Sigmoid};
use rand::Rng;
use rand_distr::StandardNormal;
use std::path::Path;

const DEFAULT_TIME_LIMIT: f64 = 20.0;
const CONTROL_TIMESTEP: f64 = 0.02;
const WALK_SPEED: f64 = 0.5;

const WALLS: [&str; 4] = ["wall_px", "wall_py", "wall_nx", "wall_ny"];

const KEYS: &[ObsKey] = &[
    ObsKey {
        name: "egocentric_state",
        size: 44,
    },
    ObsKey {
        name: "torso_velocity",
        size: 3,
    },
    ObsKey {
        name: "torso_upright",
        size: 1,
    },
    ObsKey {
        name: "imu",
        size: 6,
    },
    ObsKey {
        name: "force_torque",
        size: 24,
    },
];

/// `IMU` sensors (types gyro and accelerometer), in model (sensor id) order, as
/// `Physics._get_sensor_names` lists them.
const IMU_SENSORS: [&str; 2] = ["imu_accel", "imu_gyro"];
/// The force and torque sensors, in model order.
const FORCE_TORQUE_SENSORS: [&str; 8] = [
    "force_toe_front_left",
    "force_toe_front_right",
    "force_toe_back_right",
    "force_toe_back_left",
    "torque_toe_front_left",
    "torque_toe_front_right",
    "torque_toe_back_right",
    "torque_toe_back_left",
];

/// Python's `str(float)` for the values used here (shortest round-trip form,
/// with a `.0` on integers, e.g. `10.0`).
fn py_float(x: f64) -> String {
    format!("{x:?}")
}

/// `make_model(floor_size, terrain=False, rangefinders=False,
/// walls_and_ball=False)` applied to the text of `quadruped.xml`.
fn make_model(xml: String, floor_size: Option<f64>) -> Result<String, String> {
    let mut xml = xml;
    if let Some(size) = floor_size {
        let s = py_float(size);
        xml = xml::set_attribute(&xml, "geom", "floor", "size", &format!("{s} {s} .5"))?;
    }
    // Walls, ball and target.
    for wall in WALLS {
        xml = xml::remove_element(&xml, "geom", wall)?;
    }
    xml = xml::remove_element(&xml, "body", "ball")?;
    xml = xml::remove_element(&xml, "site", "target")?;
    // Terrain.
    xml = xml::remove_element(&xml, "geom", "terrain")?;
    // Rangefinders (`findall('.//rangefinder')`: none is not an error).
    let (xml, _removed) = xml::remove_all(&xml, "rangefinder")?;
    Ok(xml)
}

struct Move {
    desired_speed: f64,
    root_qpos: usize,
    torso_body: usize,
    /// qpos and qvel addresses of the hinge joints, in joint id order.
    hinge_qpos: Vec<usize>,
    hinge_dof: Vec<usize>,
    velocimeter: usize,
    imu: [usize; 2],
    force_torque: [usize; 8],
}

pub fn walk(dir: &Path) -> Result<(Physics, Box<dyn Task>), String> {
    let floor_size = DEFAULT_TIME_LIMIT * WALK_SPEED;
    let physics = suite::load(dir, "quadruped.xml", |xml| {
        make_model(xml, Some(floor_size))
    })?;
    let root = physics.id(Obj::Joint, "root")?;
    let hinges: Vec<usize> = (0..physics.njnt())
        .filter(|&j| physics.jnt_type(j) == JNT_HINGE)
        .collect();
    let sensor = |name: &str| physics.id(Obj::Sensor, name);
    let imu = [sensor(IMU_SENSORS[0])?, sensor(IMU_SENSORS[1])?];
    let mut force_torque = [0; 8];
    for (id, name) in force_torque.iter_mut().zip(FORCE_TORQUE_SENSORS) {
        *id = sensor(name)?;
    }
    let task = Move {
        desired_speed: WALK_SPEED,
        root_qpos: physics.jnt_qposadr(root),
        torso_body: physics.id(Obj::Body, "torso")?,
        hinge_qpos: hinges.iter().map(|&j| physics.jnt_qposadr(j)).collect(),
        hinge_dof: hinges.iter().map(|&j| physics.jnt_dofadr(j)).collect(),
        velocimeter: sensor("velocimeter")?,
        imu,
        force_torque,
    };
    let ego = 2 * task.hinge_qpos.len() + physics.na();
    if ego != KEYS[0].size {
        return Err(format!(
            "egocentric_state has {ego} values, expected {}",
            KEYS[0].size
        ));
    }
    let ft: usize = force_torque.iter().map(|&s| physics.sensor(s).len()).sum();
    let imu_len: usize = imu.iter().map(|&s| physics.sensor(s).len()).sum();
    if ft != 24 || imu_len != 6 {
        return Err(format!(
            "force_torque has {ft} values and imu {imu_len}, expected 24 and 6"
        ));
    }
    Ok((physics, Box::new(task)))
}

impl Move {
    fn torso_upright(&self, p: &Physics) -> f64 {
        p.xmat(self.torso_body)[8]
    }
    fn torso_velocity<'a>(&self, p: &'a Physics) -> &'a [f64] {
        p.sensor(self.velocimeter)
    }

    /// `_find_non_contacting_height(physics, orientation)` at x = y = 0: from
    /// z = 0 up in 1 cm steps until the reset model has no contacts.
    fn find_non_contacting_height(&self, p: &mut Physics, orientation: [f64; 4]) {
        let mut z = 0.0;
        let mut attempts = 0;
        loop {
            // `with physics.reset_context()`: reset, set the root, after_reset.
            p.reset();
            let a = self.root_qpos;
            p.qpos_mut()[a..a + 3].copy_from_slice(&[0.0, 0.0, z]);
            p.qpos_mut()[a + 3..a + 7].copy_from_slice(&orientation);
            p.after_reset();
            let ncon = p.ncon();
            z += 0.01;
            attempts += 1;
            if ncon == 0 {
                return;
            }
            assert!(
                attempts <= 10000,
                "Failed to find a non-contacting configuration."
            );
        }
    }
}

impl Task for Move {
    fn obs_keys(&self) -> &'static [ObsKey] {
        KEYS
    }
    fn time_limit(&self) -> f64 {
        DEFAULT_TIME_LIMIT
    }
    fn control_timestep(&self) -> Option<f64> {
        Some(CONTROL_TIMESTEP)
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut TaskRng) {
        let mut q: [f64; 4] = std::array::from_fn(|_| rng.sample(StandardNormal));
        // `orientation /= np.linalg.norm(orientation)`.
        let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        q.iter_mut().for_each(|x| *x /= norm);
        self.find_non_contacting_height(p, q);
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        let mut at = 0;
        let mut put = |values: &[f64]| {
            out[at..at + values.len()].copy_from_slice(values);
            at += values.len();
        };
        // egocentric_state: hinge qpos, hinge qvel, act.
        let (qpos, qvel) = (p.qpos(), p.qvel());
        put(&self.hinge_qpos.iter().map(|&i| qpos[i]).collect::<Vec<_>>());
        put(&self.hinge_dof.iter().map(|&i| qvel[i]).collect::<Vec<_>>());
        put(p.act());
        put(self.torso_velocity(p));
        put(&[self.torso_upright(p)]);
        for &s in &self.imu {
            put(p.sensor(s));
        }
        for &s in &self.force_torque {
            put(&p.sensor(s).iter().map(|x| x.asinh()).collect::<Vec<_>>());
        }
        debug_assert_eq!(at, out.len());
    }

    fn reward(&self, p: &Physics) -> f64 {
        let speed = self.desired_speed;
        let move_reward = tolerance(
            self.torso_velocity(p)[0],
            (speed, f64::INFINITY),
            speed,
            Sigmoid::Linear,
            0.5,
        );
        // `_upright_reward(physics)`, deviation_angle = 0: cos(0) = 1.
        let deviation = 1.0;
        let upright = tolerance(
            self.torso_upright(p),
            (deviation, f64::INFINITY),
            1.0 + deviation,
            Sigmoid::Linear,
            0.0,
        );
        upright * move_reward
    }
}

/// Text edits of an MJCF string, standing in for the lxml edits of
/// `make_model`: a scanner over tags (comments, processing instructions,
/// CDATA and declarations skipped; quoted attribute values may hold `>`).
mod xml {
    use std::ops::Range;

    #[derive(Clone, Copy, Debug, PartialEq, Eq)]
    enum Kind {
        Open,
        SelfClosing,
        Close,
    }

    /// One tag: its byte span in the text (from `<` to after `>`) and name.
    #[derive(Debug)]
    struct Tag<'a> {
        span: Range<usize>,
        name: &'a str,
        kind: Kind,
    }

    fn is_name_end(c: u8) -> bool {
        c.is_ascii_whitespace() || c == b'/' || c == b'>'
    }

    /// The end (exclusive) of `close` searched from `from`, or an error.
    fn skip_past(xml: &str, from: usize, close: &str, what: &str) -> Result<usize, String> {
        xml[from..]
            .find(close)
            .map(|i| from + i + close.len())
            .ok_or_else(|| format!("unterminated {what} at byte {from}"))
    }

    /// The next element tag at or after byte `from`.
    fn next_tag(xml: &str, mut from: usize) -> Result<Option<Tag<'_>>, String> {
        let b = xml.as_bytes();
        loop {
            let Some(i) = xml[from..].find('<') else {
                return Ok(None);
            };
            let start = from + i;
            let rest = &xml[start..];
            if rest.starts_with("<!--") {
                from = skip_past(xml, start + 4, "-->", "comment")?;
                continue;
            }
            if rest.starts_with("<![CDATA[") {
                from = skip_past(xml, start, "]]>", "CDATA section")?;
                continue;
            }
            if rest.starts_with("<?") {
                from = skip_past(xml, start, "?>", "processing instruction")?;
                continue;
            }
            if rest.starts_with("<!") {
                from = skip_past(xml, start, ">", "declaration")?;
                continue;
            }
            let closing = rest.starts_with("</");
            let name_start = start + if closing { 2 } else { 1 };
            let mut j = name_start;
            while j < b.len() && !is_name_end(b[j]) {
                j += 1;
            }
            let name = &xml[name_start..j];
            if name.is_empty() {
                return Err(format!("tag without a name at byte {start}"));
            }
            // Find the closing '>' outside quoted attribute values.
            let mut quote = None;
            while j < b.len() {
                match (quote, b[j]) {
                    (None, b'"' | b'\'') => quote = Some(b[j]),
                    (Some(q), c) if c == q => quote = None,
                    (None, b'>') => break,
                    _ => {}
                }
                j += 1;
            }
            if j >= b.len() {
                return Err(format!("unterminated tag <{name} at byte {start}"));
            }
            let kind = if closing {
                Kind::Close
            } else if b[j - 1] == b'/' {
                Kind::SelfClosing
            } else {
                Kind::Open
            };
            return Ok(Some(Tag {
                span: start..j + 1,
                name,
                kind,
            }));
        }
    }

    /// The attributes of a start tag, as (name, byte range of the value in `xml`).
    fn attributes<'a>(xml: &'a str, tag: &Tag<'a>) -> Result<Vec<(&'a str, Range<usize>)>, String> {
        let b = xml.as_bytes();
        let end = tag.span.end - 1; // the '>'
        let mut i = tag.span.start + 1 + tag.name.len();
        let mut out = Vec::new();
        loop {
            while i < end && b[i].is_ascii_whitespace() {
                i += 1;
            }
            if i >= end || b[i] == b'/' {
                return Ok(out);
            }
            let name_start = i;
            while i < end && b[i] != b'=' && !b[i].is_ascii_whitespace() {
                i += 1;
            }
            let name = &xml[name_start..i];
            while i < end && b[i].is_ascii_whitespace() {
                i += 1;
            }
            let bad = || {
                format!(
                    "malformed attribute {name:?} in <{}> at byte {}",
                    tag.name, tag.span.start
                )
            };
            if i >= end || b[i] != b'=' {
                return Err(bad());
            }
            i += 1;
            while i < end && b[i].is_ascii_whitespace() {
                i += 1;
            }
            if i >= end || (b[i] != b'"' && b[i] != b'\'') {
                return Err(bad());
            }
            let q = b[i];
            let value_start = i + 1;
            let value_end = xml[value_start..end]
                .find(q as char)
                .map(|k| value_start + k)
                .ok_or_else(bad)?;
            out.push((name, value_start..value_end));
            i = value_end + 1;
        }
    }

    /// The first element (document order) with this tag and, if given, this
    /// `name` attribute: its start tag and the byte span of the whole element.
    fn find<'a>(
        xml: &'a str,
        tag: &str,
        name: Option<&str>,
    ) -> Result<Option<(Tag<'a>, Range<usize>)>, String> {
        let mut from = 0;
        while let Some(t) = next_tag(xml, from)? {
            from = t.span.end;
            if t.kind == Kind::Close || t.name != tag {
                continue;
            }
            if let Some(want) = name {
                let attrs = attributes(xml, &t)?;
                if !attrs
                    .iter()
                    .any(|(n, v)| *n == "name" && &xml[v.clone()] == want)
                {
                    continue;
                }
            }
            if t.kind == Kind::SelfClosing {
                let span = t.span.clone();
                return Ok(Some((t, span)));
            }
            // Find the matching end tag.
            let mut depth = 1usize;
            let mut at = t.span.end;
            loop {
                let Some(u) = next_tag(xml, at)? else {
                    return Err(format!("<{tag}> at byte {} is never closed", t.span.start));
                };
                at = u.span.end;
                match u.kind {
                    Kind::Open => depth += 1,
                    Kind::SelfClosing => {}
                    Kind::Close => {
                        depth -= 1;
                        if depth == 0 {
                            if u.name != tag {
                                return Err(format!(
                                    "<{tag}> at byte {} is closed by </{}>",
                                    t.span.start, u.name
                                ));
                            }
                            let span = t.span.start..u.span.end;
                            return Ok(Some((t, span)));
                        }
                    }
                }
            }
        }
        Ok(None)
    }

    fn not_found(tag: &str, name: &str) -> String {
        format!("element with tag {tag:?} and name {name:?} not found")
    }

    /// Widens `span` to its whole line when only whitespace surrounds it there.
    fn whole_line(xml: &str, span: Range<usize>) -> Range<usize> {
        let before = &xml[..span.start];
        let line_start = before.rfind('\n').map_or(0, |i| i + 1);
        let after = &xml[span.end..];
        let line_end = after.find('\n').map_or(xml.len(), |i| span.end + i + 1);
        let blank = |s: &str| s.trim().is_empty();
        if blank(&xml[line_start..span.start]) && blank(&xml[span.end..line_end]) {
            line_start..line_end
        } else {
            span
        }
    }

    fn cut(xml: &str, span: Range<usize>) -> String {
        let span = whole_line(xml, span);
        let mut out = String::with_capacity(xml.len() - span.len());
        out.push_str(&xml[..span.start]);
        out.push_str(&xml[span.end..]);
        out
    }

    /// Removes the first `<tag name="name">` element with all its children
    /// (`xml_tools.find_element` + `remove`); an error if there is none.
    pub fn remove_element(xml: &str, tag: &str, name: &str) -> Result<String, String> {
        let (_, span) = find(xml, tag, Some(name))?.ok_or_else(|| not_found(tag, name))?;
        Ok(cut(xml, span))
    }

    /// Removes every `<tag>` element (`findall('.//tag')` + `remove`); returns
    /// the text and how many were removed.
    pub fn remove_all(xml: &str, tag: &str) -> Result<(String, usize), String> {
        let mut xml = xml.to_string();
        let mut n = 0;
        while let Some((_, span)) = find(&xml, tag, None)? {
            xml = cut(&xml, span);
            n += 1;
        }
        Ok((xml, n))
    }

    fn escape(value: &str) -> String {
        value
            .replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('"', "&quot;")
    }

    /// Sets attribute `attr` of the first `<tag name="name">` to `value`, adding
    /// it if absent; an error if there is no such element.
    pub fn set_attribute(
        xml: &str,
        tag: &str,
        name: &str,
        attr: &str,
        value: &str,
    ) -> Result<String, String> {
        let (t, _) = find(xml, tag, Some(name))?.ok_or_else(|| not_found(tag, name))?;
        let value = escape(value);
        let attrs = attributes(xml, &t)?;
        let (range, text) = match attrs.iter().find(|(n, _)| *n == attr) {
            Some((_, v)) => (v.clone(), value),
            None => {
                let end = t.span.end - if t.kind == Kind::SelfClosing { 2 } else { 1 };
                (end..end, format!(" {attr}=\"{value}\""))
            }
        };
        let mut out = String::with_capacity(xml.len() + text.len());
        out.push_str(&xml[..range.start]);
        out.push_str(&text);
        out.push_str(&xml[range.end..]);
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::xml::{remove_all, remove_element, set_attribute};

    const SNIPPET: &str = r#"<mujoco model="m">
  <!-- <geom name="floor" size="1 1 1"/> in a comment -->
  <worldbody>
    <geom name="floor" type="plane" size="15 15 .5" material="grid"/>
    <geom name="wall" pos="0 0 1"/> <site name="target" size=".4"/>
    <body name="torso" pos="0 0 .57">
      <body name="torso_child"><geom name="ball" note="a > b"/></body>
    </body>
    <body name="ball" pos="0 0 3">
      <freejoint name="ball_root"/>
      <body name="inner"><geom name="ball"/></body>
      <geom name="ball2" size=".15"></geom>
    </body>
    <geom name='quoted' size="1"></geom>
  </worldbody>
  <sensor>
    <accelerometer name="imu_accel" site="torso"/>
    <rangefinder name="rf_00" site="rf_00"/>
    <rangefinder name="rf_01" site="rf_01"></rangefinder>
  </sensor>
</mujoco>
"#;

    #[test]
    fn removes_a_body_with_its_children() {
        let out = remove_element(SNIPPET, "body", "ball").unwrap();
        assert!(!out.contains("ball_root"));
        assert!(!out.contains("inner"));
        assert!(!out.contains("ball2"));
        assert!(!out.contains("pos=\"0 0 3\""));
        // The whole line goes; the rest is untouched.
        let expected = SNIPPET.replace(
            "    <body name=\"ball\" pos=\"0 0 3\">\n      <freejoint name=\"ball_root\"/>\n      <body name=\"inner\"><geom name=\"ball\"/></body>\n      <geom name=\"ball2\" size=\".15\"></geom>\n    </body>\n",
            "",
        );
        assert_eq!(out, expected);
        // A geom named "ball" inside the torso is found first for tag geom.
        let out = remove_element(SNIPPET, "geom", "ball").unwrap();
        assert!(out.contains("<body name=\"torso_child\"></body>"));
        assert!(out.contains("<body name=\"inner\"><geom name=\"ball\"/></body>"));
    }

    #[test]
    fn removes_self_closing_and_paired_elements() {
        // Two elements on one line: only the element's own text goes.
        let out = remove_element(SNIPPET, "geom", "wall").unwrap();
        assert!(out.contains("\n     <site name=\"target\" size=\".4\"/>\n"));
        let out = remove_element(&out, "site", "target").unwrap();
        assert!(!out.contains("wall") && !out.contains("target"));
        let out = remove_element(SNIPPET, "geom", "quoted").unwrap();
        assert!(!out.contains("quoted"));
        assert_eq!(
            out.len(),
            SNIPPET.len() - "    <geom name='quoted' size=\"1\"></geom>\n".len()
        );
    }

    #[test]
    fn missing_elements_are_errors() {
        let err = remove_element(SNIPPET, "geom", "nope").unwrap_err();
        assert!(
            err.contains("\"geom\"") && err.contains("\"nope\""),
            "{err}"
        );
        // The tag must match too: there is a body "torso" but no geom "torso".
        assert!(remove_element(SNIPPET, "geom", "torso").is_err());
        assert!(set_attribute(SNIPPET, "geom", "nope", "size", "1").is_err());
        // Malformed text gives errors, not panics.
        assert!(remove_element("<a><geom name=\"x\">", "geom", "x").is_err());
        assert!(remove_element("<a><geom name=\"x\"", "geom", "x").is_err());
        assert!(remove_element("<a><geom name=\"x\"></body></a>", "geom", "x").is_err());
    }

    #[test]
    fn removes_all_of_a_tag() {
        let (out, n) = remove_all(SNIPPET, "rangefinder").unwrap();
        assert_eq!(n, 2);
        assert!(!out.contains("rangefinder") && !out.contains("rf_0"));
        assert!(out.contains("<accelerometer name=\"imu_accel\" site=\"torso\"/>\n  </sensor>"));
        let (same, n) = remove_all(&out, "rangefinder").unwrap();
        assert_eq!((same.as_str(), n), (out.as_str(), 0));
    }

    #[test]
    fn sets_an_attribute() {
        let out = set_attribute(SNIPPET, "geom", "floor", "size", "10.0 10.0 .5").unwrap();
        assert!(out.contains(
            "<geom name=\"floor\" type=\"plane\" size=\"10.0 10.0 .5\" material=\"grid\"/>"
        ));
        // The commented-out floor is not touched.
        assert!(out.contains("<!-- <geom name=\"floor\" size=\"1 1 1\"/> in a comment -->"));
        let out = set_attribute(SNIPPET, "geom", "wall", "size", "1 2").unwrap();
        assert!(out.contains("<geom name=\"wall\" pos=\"0 0 1\" size=\"1 2\"/>"));
        let out = set_attribute(SNIPPET, "geom", "quoted", "rgba", "1 0 0 1").unwrap();
        assert!(out.contains("<geom name='quoted' size=\"1\" rgba=\"1 0 0 1\"></geom>"));
    }

    /// The sizes dm_control's `quadruped.make_model(floor_size=10.0)` compiles
    /// to (measured in the venv's Python: nbody 18, ngeom 20, nsite 29,
    /// nsensordata 36, nq 23, nv 22, nu 12, na 12, floor size 10 10 .5).
    #[test]
    fn compiled_model_matches_dm_control() {
        use crate::mujoco::Obj;
        let dir = crate::tasks::suite_dir().expect("dm_control suite (run scripts/setup.sh)");
        let (p, _) = super::walk(&dir).unwrap();
        let sizes = (
            p.nbody(),
            p.ngeom(),
            p.nsite(),
            p.nsensordata(),
            p.nq(),
            p.nv(),
            p.nu(),
            p.na(),
        );
        assert_eq!(sizes, (18, 20, 29, 36, 23, 22, 12, 12));
        assert_eq!(
            p.geom_size(p.id(Obj::Geom, "floor").unwrap()),
            [10.0, 10.0, 0.5]
        );
        for gone in [
            "wall_px", "wall_py", "wall_nx", "wall_ny", "terrain", "ball",
        ] {
            assert!(p.id(Obj::Geom, gone).is_err(), "{gone}");
        }
        assert!(p.id(Obj::Site, "target").is_err());
        assert!(p.id(Obj::Sensor, "rf_00").is_err());
        assert!(p.id(Obj::Site, "rf_00").is_ok());
    }

    #[test]
    fn python_float_format() {
        assert_eq!(
            super::py_float(super::DEFAULT_TIME_LIMIT * super::WALK_SPEED),
            "10.0"
        );
        assert_eq!(super::py_float(0.5), "0.5");
    }
}

//! A model being edited before it compiles: MuJoCo's own model-editing API,
//! mjSpec, through mujoco-rs's `MjSpec`. It stands in for the lxml edits that
//! dm_control's Python tasks make to their MJCF (quadruped's `make_model`):
//! parse the XML with its include files, find elements by kind and name, set
//! a geom's size, delete elements (a body with its subtree), compile.
//!
//! Every call is mujoco-rs's safe API (`MjSpec::from_xml_vfs`, `geom_mut`,
//! `body_mut`, ..., `sensor_iter_mut`, `SpecObject::delete`,
//! `MjSpec::compile_with_vfs`); no raw FFI. A missing element is an error that
//! names it, never a panic. Deleting elements keeps the order of the rest, so
//! the compiled model is the one the edited XML compiles to, ids included.

use super::{Obj, Physics};
use mujoco_rs::prelude::{MjSpec, MjtSensor, SpecObject};
use mujoco_rs::wrappers::MjVfs;

/// The kinds of sensors that can be deleted all at once.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SensorType {
    Rangefinder,
}

impl SensorType {
    fn mjt(self) -> MjtSensor {
        match self {
            SensorType::Rangefinder => MjtSensor::mjSENS_RANGEFINDER,
        }
    }
}

/// An MJCF model parsed into an mjSpec, with the files it includes.
pub struct ModelSpec {
    spec: MjSpec,
    /// The model and its assets, for the compiler (as `mj_loadXML` passes them).
    vfs: MjVfs,
}

/// The name MuJoCo's element lists use for a kind of object.
fn kind_name(kind: Obj) -> &'static str {
    match kind {
        Obj::Body => "body",
        Obj::Joint => "joint",
        Obj::Geom => "geom",
        Obj::Site => "site",
        Obj::Sensor => "sensor",
        Obj::Actuator => "actuator",
    }
}

fn not_found(kind: Obj, name: &str) -> String {
    format!("the model has no {} named {name:?}", kind_name(kind))
}

/// mujoco-rs panics on a name with a NUL byte; such a name is an error here.
fn check_name(kind: Obj, name: &str) -> Result<(), String> {
    if name.contains('\0') {
        return Err(format!(
            "{} name {name:?} holds a NUL byte",
            kind_name(kind)
        ));
    }
    Ok(())
}

impl ModelSpec {
    /// Parses MJCF from a string, with named assets for its `<include
    /// file=...>`s (as [`Physics::from_xml`] takes them).
    pub fn parse(xml: &str, assets: &[(String, Vec<u8>)]) -> Result<ModelSpec, String> {
        super::init_logging();
        let vfs = super::vfs(xml, assets)?;
        let spec = MjSpec::from_xml_vfs(super::MODEL_FILE, &vfs).map_err(|e| e.to_string())?;
        Ok(ModelSpec { spec, vfs })
    }

    /// Sets the size of the geom `name` (MJCF's `size`, all three values).
    pub fn set_geom_size(&mut self, name: &str, size: [f64; 3]) -> Result<(), String> {
        check_name(Obj::Geom, name)?;
        let geom = self
            .spec
            .geom_mut(name)
            .ok_or_else(|| not_found(Obj::Geom, name))?;
        *geom.size_mut() = size;
        Ok(())
    }

    /// Deletes the element of this kind named `name`; a body goes with its
    /// subtree (bodies, joints, geoms, sites, lights, ...).
    pub fn delete(&mut self, kind: Obj, name: &str) -> Result<(), String> {
        check_name(kind, name)?;
        let s = &mut self.spec;
        // SAFETY (each arm): the handle was just found, is deleted once and is
        // dropped at the end of the arm; no other handle into the spec is alive.
        let deleted = match kind {
            Obj::Body => s.body_mut(name).map(|e| unsafe { e.delete() }),
            Obj::Joint => s.joint_mut(name).map(|e| unsafe { e.delete() }),
            Obj::Geom => s.geom_mut(name).map(|e| unsafe { e.delete() }),
            Obj::Site => s.site_mut(name).map(|e| unsafe { e.delete() }),
            Obj::Sensor => s.sensor_mut(name).map(|e| unsafe { e.delete() }),
            Obj::Actuator => s.actuator_mut(name).map(|e| unsafe { e.delete() }),
        };
        deleted
            .ok_or_else(|| not_found(kind, name))?
            .map_err(|e| format!("cannot delete {} {name:?}: {e}", kind_name(kind)))
    }

    /// Deletes every sensor of this type (none is not an error); returns how
    /// many went.
    pub fn delete_sensors(&mut self, sensor_type: SensorType) -> Result<usize, String> {
        let want = sensor_type.mjt();
        let mut n = 0;
        // Deleting changes the list, so each pass starts again from its head.
        while let Some(sensor) = self.spec.sensor_iter_mut().find(|s| s.type_() == want) {
            // SAFETY: the iterator is gone (`find` consumed it); this handle is
            // deleted once and not used after.
            unsafe { sensor.delete() }
                .map_err(|e| format!("cannot delete a {sensor_type:?} sensor: {e}"))?;
            n += 1;
        }
        Ok(n)
    }

    /// Compiles the edited model (with the assets, as `mj_loadXML` does).
    pub fn compile(mut self) -> Result<Physics, String> {
        let model = self
            .spec
            .compile_with_vfs(&self.vfs)
            .map_err(|e| e.to_string())?;
        Physics::from_model(model)
    }
}

#[cfg(test)]
mod tests {
    use super::{ModelSpec, Obj, SensorType};

    const MODEL: &str = r#"<mujoco model="m">
  <include file="./common/extra.xml"/>
  <worldbody>
    <geom name="floor" type="plane" size="15 15 .5"/>
    <geom name="wall" type="box" pos="0 0 1" size=".1 .1 .1"/>
    <site name="target" size=".4"/>
    <body name="torso" pos="0 0 .57">
      <freejoint name="root"/>
      <geom name="torso" size=".1"/>
      <site name="rf_00"/>
      <site name="rf_01"/>
    </body>
    <body name="ball" pos="0 0 3">
      <freejoint name="ball_root"/>
      <geom name="ball" size=".15"/>
      <body name="inner"><joint name="spin"/><geom name="ball2" size=".05"/></body>
    </body>
    <geom name="last" size=".1" pos="3 0 0"/>
  </worldbody>
  <sensor>
    <accelerometer name="imu_accel" site="rf_00"/>
    <rangefinder name="rf_00" site="rf_00"/>
    <gyro name="imu_gyro" site="rf_00"/>
    <rangefinder name="rf_01" site="rf_01"/>
  </sensor>
</mujoco>
"#;

    const EXTRA: &str = r#"<mujoco><asset><material name="grid"/></asset></mujoco>"#;

    fn spec() -> ModelSpec {
        let assets = [("./common/extra.xml".to_string(), EXTRA.as_bytes().to_vec())];
        ModelSpec::parse(MODEL, &assets).unwrap()
    }

    #[test]
    fn unedited_compiles_like_the_xml() {
        let p = spec().compile().unwrap();
        assert_eq!((p.nbody(), p.ngeom(), p.nsite(), p.nq()), (4, 6, 3, 15));
        assert_eq!(p.nsensordata(), 3 + 1 + 3 + 1);
        assert!(p.id(Obj::Geom, "ball2").is_ok());
    }

    #[test]
    fn deletes_a_body_with_its_subtree_and_keeps_the_order() {
        let mut s = spec();
        s.delete(Obj::Body, "ball").unwrap();
        let p = s.compile().unwrap();
        assert_eq!((p.nbody(), p.ngeom(), p.nq()), (2, 4, 7));
        for (kind, name) in [
            (Obj::Body, "inner"),
            (Obj::Geom, "ball"),
            (Obj::Geom, "ball2"),
            (Obj::Joint, "ball_root"),
            (Obj::Joint, "spin"),
        ] {
            assert!(p.id(kind, name).is_err(), "{name}");
        }
        // The others keep their order (the world's geoms, then the torso's).
        let ids: Vec<usize> = ["floor", "wall", "last", "torso"]
            .iter()
            .map(|g| p.id(Obj::Geom, g).unwrap())
            .collect();
        assert_eq!(ids, [0, 1, 2, 3]);
    }

    #[test]
    fn deletes_geoms_and_sites_and_sets_a_size() {
        let mut s = spec();
        s.delete(Obj::Geom, "wall").unwrap();
        s.delete(Obj::Site, "target").unwrap();
        s.set_geom_size("floor", [10.0, 10.0, 0.5]).unwrap();
        let p = s.compile().unwrap();
        assert!(p.id(Obj::Geom, "wall").is_err());
        assert!(p.id(Obj::Site, "target").is_err());
        assert_eq!(p.id(Obj::Site, "rf_00"), Ok(0));
        assert_eq!(p.geom_size(0), [10.0, 10.0, 0.5]);
        assert_eq!(p.id(Obj::Geom, "torso"), Ok(2));
    }

    #[test]
    fn deletes_all_sensors_of_a_type() {
        let mut s = spec();
        assert_eq!(s.delete_sensors(SensorType::Rangefinder), Ok(2));
        assert_eq!(s.delete_sensors(SensorType::Rangefinder), Ok(0));
        let p = s.compile().unwrap();
        assert_eq!(p.nsensordata(), 6);
        assert_eq!(p.id(Obj::Sensor, "imu_accel"), Ok(0));
        assert_eq!(p.id(Obj::Sensor, "imu_gyro"), Ok(1));
        assert!(p.id(Obj::Sensor, "rf_00").is_err());
        // The sites the rangefinders used stay.
        assert!(p.id(Obj::Site, "rf_01").is_ok());
    }

    #[test]
    fn missing_elements_are_errors_that_name_them() {
        let mut s = spec();
        let err = s.delete(Obj::Geom, "nope").unwrap_err();
        assert!(err.contains("geom") && err.contains("\"nope\""), "{err}");
        // The kind must match too: there is a body "inner" but no geom "inner".
        let err = s.delete(Obj::Geom, "inner").unwrap_err();
        assert!(err.contains("geom") && err.contains("\"inner\""), "{err}");
        let err = s.set_geom_size("nope", [1.0; 3]).unwrap_err();
        assert!(err.contains("\"nope\""), "{err}");
        assert!(s.delete(Obj::Site, "a\0b").is_err());
        // A name deleted once is gone the second time.
        s.delete(Obj::Site, "target").unwrap();
        assert!(s.delete(Obj::Site, "target").is_err());
        // The world body cannot go.
        assert!(s.delete(Obj::Body, "world").is_err());
        // The model still compiles.
        assert!(s.compile().is_ok());
    }

    #[test]
    fn bad_xml_and_missing_includes_are_errors() {
        assert!(ModelSpec::parse("<mujoco><worldbody>", &[]).is_err());
        assert!(ModelSpec::parse("not xml", &[]).is_err());
        let err = ModelSpec::parse(MODEL, &[]).err().unwrap();
        assert!(err.contains("extra.xml"), "{err}");
        // A deletion that leaves a dangling reference fails at compile time.
        let mut s = spec();
        s.delete(Obj::Site, "rf_01").unwrap();
        assert!(s.compile().is_err());
    }
}

//! The physics of one task: MuJoCo 3.17 through the `mujoco-rs` crate, with the
//! accessors the tasks read and write; [`ModelSpec`] edits a model (mjSpec)
//! before it compiles.
//!
//! [`Physics`] owns one `mjModel` and one `mjData` (`MjData<Box<MjModel>>`). The
//! step reproduces dm_control's `Physics.step` exactly (its `legacy_step` path),
//! and the reset helpers reproduce `Physics.reset` and `after_reset`, so that
//! trajectories match dm_control to rounding. MuJoCo's warnings go to stderr and
//! are counted; an error prints its message and ends the process (mujoco-rs's
//! log hook exits with status 1: an `mju_error` is a MuJoCo bug or
//! out-of-memory, not bad user input).

use mujoco_rs::mujoco_c::mjModel;
use mujoco_rs::prelude::{
    MjData, MjLogMessage, MjModel, MjtDisableBit, MjtIntegrator, MjtLogLevel, MjtObjBase, MjtState,
};
use mujoco_rs::wrappers::MjVfs;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Once;

mod spec;
pub use spec::{ModelSpec, SensorType};

/// The kinds of named MuJoCo objects the tasks look up.
#[derive(Clone, Copy, Debug)]
pub enum Obj {
    Body = 0,
    Joint = 1,
    Geom = 2,
    Site = 3,
    Sensor = 4,
    Actuator = 5,
}

impl Obj {
    fn mjt(self) -> MjtObjBase {
        match self {
            Obj::Body => MjtObjBase::mjOBJ_BODY,
            Obj::Joint => MjtObjBase::mjOBJ_JOINT,
            Obj::Geom => MjtObjBase::mjOBJ_GEOM,
            Obj::Site => MjtObjBase::mjOBJ_SITE,
            Obj::Sensor => MjtObjBase::mjOBJ_SENSOR,
            Obj::Actuator => MjtObjBase::mjOBJ_ACTUATOR,
        }
    }
}

/// MuJoCo joint types (`mjtJoint`).
pub const JNT_FREE: i32 = 0;
pub const JNT_BALL: i32 = 1;
pub const JNT_SLIDE: i32 = 2;
pub const JNT_HINGE: i32 = 3;

/// The state components a segment stores and a reset restores.
const STATE: u32 = MjtState::mjSTATE_INTEGRATION as u32;

/// A compiled model and its simulation data. Not shared between threads; it can
/// move to another thread (`Send`), as MuJoCo allows.
pub struct Physics {
    data: MjData<Box<MjModel>>,
    rk4: bool,
}

static WARNINGS: AtomicUsize = AtomicUsize::new(0);
static HANDLER: Once = Once::new();

/// MuJoCo's default handler prints warnings to stdout, where they would corrupt
/// JSON output: they go to stderr instead, counted.
fn on_message(message: &MjLogMessage) {
    let body = message.body().unwrap_or_default();
    let sep = if body.is_empty() { "" } else { ": " };
    match message.level() {
        MjtLogLevel::mjLOG_ERROR => {
            tracing::error!("mujoco: {}{sep}{body}", message.subject())
        }
        MjtLogLevel::mjLOG_WARNING => {
            WARNINGS.fetch_add(1, Ordering::Relaxed);
            tracing::warn!("mujoco: {}{sep}{body}", message.subject());
        }
        _ => {}
    }
}

/// Number of MuJoCo warnings raised in this process so far (divergence, bad qacc,
/// contact buffer full, ...). They are also printed to stderr.
pub fn warning_count() -> usize {
    WARNINGS.load(Ordering::Relaxed)
}

macro_rules! slice_fields {
    (@get $s:ident, data, $get:ident) => { $s.data.$get() };
    (@get $s:ident, data, $get:ident flat) => { $s.data.$get().as_flattened() };
    (@get $s:ident, model, $get:ident) => { $s.data.model().$get() };
    (@get $s:ident, model, $get:ident flat) => { $s.data.model().$get().as_flattened() };
    (@mut $s:ident, data, $get:ident) => { $s.data.$get() };
    (@mut $s:ident, data, $get:ident flat) => { $s.data.$get().as_flattened_mut() };
    // SAFETY (model): only values are written; no size, address or index changes.
    (@mut $s:ident, model, $get:ident) => { unsafe { $s.data.model_mut() }.$get() };
    (@mut $s:ident, model, $get:ident flat) => {
        unsafe { $s.data.model_mut() }.$get().as_flattened_mut()
    };
    ($($(#[$doc:meta])* $name:ident, $name_mut:ident = $src:ident $get:ident $get_mut:ident $($flat:ident)?;)*) => {$(
        $(#[$doc])*
        pub fn $name(&self) -> &[f64] {
            slice_fields!(@get self, $src, $get $($flat)?)
        }
        $(#[$doc])*
        pub fn $name_mut(&mut self) -> &mut [f64] {
            slice_fields!(@mut self, $src, $get_mut $($flat)?)
        }
    )*};
}

/// The name the model's XML has in the VFS that holds it and its includes.
const MODEL_FILE: &str = "model.xml";

/// Sends MuJoCo's messages to [`on_message`]; once per process, before the
/// first model is parsed.
fn init_logging() {
    HANDLER.call_once(|| {
        // SAFETY: once per process, before this thread uses MuJoCo; another
        // thread loading a model at the same time waits on the `Once`.
        unsafe { mujoco_rs::logging::set_log_handler(on_message) }
    });
}

/// A VFS with the model's XML as [`MODEL_FILE`] and the named assets.
fn vfs(xml: &str, assets: &[(String, Vec<u8>)]) -> Result<MjVfs, String> {
    let mut vfs = MjVfs::new();
    vfs.add_from_buffer(MODEL_FILE, xml.as_bytes())
        .map_err(|e| format!("could not add the model to the VFS: {e}"))?;
    for (name, bytes) in assets {
        vfs.add_from_buffer(name, bytes)
            .map_err(|e| format!("could not add asset {name} to the VFS: {e}"))?;
    }
    Ok(vfs)
}

impl Physics {
    /// Compiles MJCF from a string with named assets (for `<include file=...>`),
    /// like `mujoco.MjModel.from_xml_string(xml, assets)`. To edit the model
    /// first, parse it with [`ModelSpec::parse`] instead.
    pub fn from_xml(xml: &str, assets: &[(String, Vec<u8>)]) -> Result<Physics, String> {
        init_logging();
        let vfs = vfs(xml, assets)?;
        let model = MjModel::from_xml_vfs(MODEL_FILE, &vfs).map_err(|e| e.to_string())?;
        Physics::from_model(model)
    }

    fn from_model(model: MjModel) -> Result<Physics, String> {
        let rk4 = model.opt().integrator == MjtIntegrator::mjINT_RK4 as i32;
        let data = MjData::try_new(Box::new(model))
            .map_err(|e| format!("mj_makeData failed (out of memory?): {e}"))?;
        Ok(Physics { data, rk4 })
    }

    /// The model in MuJoCo's binary format (`mj_saveModel`): equal bytes, equal
    /// models (sizes, ids, names, every parameter).
    pub fn model_bytes(&self) -> Result<Vec<u8>, String> {
        let model = self.data.model();
        let mut bytes = vec![0; model.size()];
        model
            .save_to_buffer(&mut bytes)
            .map_err(|e| format!("mj_saveModel failed: {e}"))?;
        Ok(bytes)
    }

    fn m(&self) -> &mjModel {
        self.data.model().ffi()
    }

    // ---- sizes ----
    pub fn nq(&self) -> usize {
        self.m().nq as usize
    }
    pub fn nv(&self) -> usize {
        self.m().nv as usize
    }
    pub fn nu(&self) -> usize {
        self.m().nu as usize
    }
    pub fn na(&self) -> usize {
        self.m().na as usize
    }
    pub fn nbody(&self) -> usize {
        self.m().nbody as usize
    }
    pub fn njnt(&self) -> usize {
        self.m().njnt as usize
    }
    pub fn ngeom(&self) -> usize {
        self.m().ngeom as usize
    }
    pub fn nsite(&self) -> usize {
        self.m().nsite as usize
    }
    pub fn nsensordata(&self) -> usize {
        self.m().nsensordata as usize
    }
    /// The physics timestep (`opt.timestep`), seconds.
    pub fn timestep(&self) -> f64 {
        self.m().opt.timestep
    }

    slice_fields! {
        /// Generalised positions (nq).
        qpos, qpos_mut = data qpos qpos_mut;
        /// Generalised velocities (nv).
        qvel, qvel_mut = data qvel qvel_mut;
        /// Warm start of the constraint solver (nv); part of the integration state.
        qacc_warmstart, qacc_warmstart_mut = data qacc_warmstart qacc_warmstart_mut;
        /// Controls (nu).
        ctrl, ctrl_mut = data ctrl ctrl_mut;
        /// Actuator activations (na).
        act, act_mut = data act act_mut;
        /// Body frame positions (nbody x 3).
        xpos_all, xpos_all_mut = data xpos xpos_mut flat;
        /// Body frame orientations, row-major (nbody x 9).
        xmat_all, xmat_all_mut = data xmat xmat_mut flat;
        /// Body frame quaternions (nbody x 4).
        xquat_all, xquat_all_mut = data xquat xquat_mut flat;
        /// Geom positions (ngeom x 3).
        geom_xpos_all, geom_xpos_all_mut = data geom_xpos geom_xpos_mut flat;
        /// Geom orientations (ngeom x 9).
        geom_xmat_all, geom_xmat_all_mut = data geom_xmat geom_xmat_mut flat;
        /// Site positions (nsite x 3).
        site_xpos_all, site_xpos_all_mut = data site_xpos site_xpos_mut flat;
        /// Site orientations (nsite x 9).
        site_xmat_all, site_xmat_all_mut = data site_xmat site_xmat_mut flat;
        /// Centre of mass of each body's subtree (nbody x 3).
        subtree_com_all, subtree_com_all_mut = data subtree_com subtree_com_mut flat;
        /// Linear velocity of each subtree's centre of mass (nbody x 3).
        subtree_linvel_all, subtree_linvel_all_mut = data subtree_linvel subtree_linvel_mut flat;
        /// Com-based body velocities, rotation then translation (nbody x 6).
        cvel_all, cvel_all_mut = data cvel cvel_mut flat;
        /// All sensor readings (nsensordata).
        sensordata, sensordata_mut = data sensordata sensordata_mut;
        /// Joint ranges (njnt x 2). A model field.
        jnt_range_all, jnt_range_all_mut = model jnt_range jnt_range_mut flat;
        /// Actuator control ranges (nu x 2). A model field.
        actuator_ctrlrange_all, actuator_ctrlrange_all_mut =
            model actuator_ctrlrange actuator_ctrlrange_mut flat;
        /// Dof damping (nv). A model field.
        dof_damping, dof_damping_mut = model dof_damping dof_damping_mut;
        /// Geom sizes (ngeom x 3). A model field.
        geom_size_all, geom_size_all_mut = model geom_size geom_size_mut flat;
        /// Site sizes (nsite x 3). A model field.
        site_size_all, site_size_all_mut = model site_size site_size_mut flat;
    }

    // ---- per-object accessors ----
    pub fn xpos(&self, body: usize) -> [f64; 3] {
        row3(self.xpos_all(), body)
    }
    pub fn xmat(&self, body: usize) -> [f64; 9] {
        row9(self.xmat_all(), body)
    }
    pub fn geom_xpos(&self, geom: usize) -> [f64; 3] {
        row3(self.geom_xpos_all(), geom)
    }
    pub fn geom_xmat(&self, geom: usize) -> [f64; 9] {
        row9(self.geom_xmat_all(), geom)
    }
    pub fn site_xpos(&self, site: usize) -> [f64; 3] {
        row3(self.site_xpos_all(), site)
    }
    pub fn site_xmat(&self, site: usize) -> [f64; 9] {
        row9(self.site_xmat_all(), site)
    }
    pub fn geom_size(&self, geom: usize) -> [f64; 3] {
        row3(self.geom_size_all(), geom)
    }
    pub fn site_size(&self, site: usize) -> [f64; 3] {
        row3(self.site_size_all(), site)
    }
    pub fn subtree_com(&self, body: usize) -> [f64; 3] {
        row3(self.subtree_com_all(), body)
    }
    pub fn subtree_linvel(&self, body: usize) -> [f64; 3] {
        row3(self.subtree_linvel_all(), body)
    }
    /// Site colours, RGBA (nsite x 4). A model field, visual only.
    pub fn site_rgba_all_mut(&mut self) -> &mut [f32] {
        // SAFETY: only values are written; no size, address or index changes.
        unsafe { self.data.model_mut() }
            .site_rgba_mut()
            .as_flattened_mut()
    }
    pub fn jnt_range(&self, joint: usize) -> [f64; 2] {
        let r = self.jnt_range_all();
        [r[2 * joint], r[2 * joint + 1]]
    }

    pub fn jnt_type(&self, joint: usize) -> i32 {
        self.data.model().jnt_type()[joint] as i32
    }
    pub fn jnt_qposadr(&self, joint: usize) -> usize {
        self.data.model().jnt_qposadr()[joint] as usize
    }
    pub fn jnt_dofadr(&self, joint: usize) -> usize {
        self.data.model().jnt_dofadr()[joint] as usize
    }
    pub fn jnt_limited(&self, joint: usize) -> bool {
        self.data.model().jnt_limited()[joint]
    }
    pub fn actuator_ctrllimited(&self, actuator: usize) -> bool {
        self.data.model().actuator_ctrllimited()[actuator]
    }
    /// The readings of one sensor (its `sensor_dim` values).
    pub fn sensor(&self, sensor: usize) -> &[f64] {
        let m = self.data.model();
        let adr = m.sensor_adr()[sensor] as usize;
        let dim = m.sensor_dim()[sensor] as usize;
        &self.sensordata()[adr..adr + dim]
    }

    /// The id of a named object, or an error naming it.
    pub fn id(&self, kind: Obj, name: &str) -> Result<usize, String> {
        let missing = || format!("the model has no {kind:?} named {name:?}");
        if name.contains('\0') {
            return Err(missing());
        }
        self.data
            .model()
            .name_to_id(kind.mjt(), name)
            .ok_or_else(missing)
    }

    /// MuJoCo warnings raised on this data so far (unstable simulation, contact
    /// buffer full, ...); dm_control treats any new one as a `PhysicsError`.
    pub fn warnings(&self) -> u64 {
        self.data.warning().iter().map(|w| w.number as u64).sum()
    }

    /// The model and data as mujoco-rs wraps them, for the renderer.
    pub(crate) fn model(&self) -> &MjModel {
        self.data.model()
    }
    pub(crate) fn data_mut(&mut self) -> &mut MjData<Box<MjModel>> {
        &mut self.data
    }
    pub(crate) fn raw_model(&self) -> *const mjModel {
        self.data.model().ffi()
    }

    // ---- contacts, time ----
    pub fn ncon(&self) -> usize {
        self.data.ffi().ncon as usize
    }
    /// The two geoms of contact `i` (< ncon).
    pub fn contact_geoms(&self, i: usize) -> (usize, usize) {
        let g = self.data.contact()[i].geom;
        (g[0] as usize, g[1] as usize)
    }
    pub fn time(&self) -> f64 {
        self.data.time()
    }
    pub fn set_time(&mut self, t: f64) {
        self.data.set_time(t)
    }

    // ---- state ----
    /// Length of the `mjSTATE_INTEGRATION` state vector.
    pub fn state_size(&self) -> usize {
        self.data.model().state_size(STATE)
    }
    /// `mj_getState(mjSTATE_INTEGRATION)`.
    pub fn state(&self) -> Vec<f64> {
        self.data.state(STATE).into_vec()
    }
    /// Writes the state into `out`, which must have length `state_size()`.
    pub fn state_into(&self, out: &mut [f64]) {
        assert_eq!(out.len(), self.state_size());
        self.data.read_state_into(STATE, out);
    }
    /// `mj_setState(mjSTATE_INTEGRATION)`; `state` must have length `state_size()`.
    pub fn set_state(&mut self, state: &[f64]) {
        assert_eq!(state.len(), self.state_size());
        self.data
            .set_state(state, STATE)
            .expect("an integration state of state_size() values");
    }

    // ---- dynamics ----
    /// `mj_resetData`.
    pub fn reset_data(&mut self) {
        self.data.reset()
    }
    /// `mj_forward`.
    pub fn forward(&mut self) {
        self.data.forward()
    }
    /// `mj_forward` with actuation disabled: dm_control's `Physics.after_reset`.
    pub fn after_reset(&mut self) {
        let old = self.data.model_opt().disableflags;
        self.data.model_opt_mut().disableflags = old | MjtDisableBit::mjDSBL_ACTUATION as i32;
        self.data.forward();
        self.data.model_opt_mut().disableflags = old;
    }
    /// dm_control's `Physics.reset()`: `mj_resetData`, then `after_reset`.
    pub fn reset(&mut self) {
        self.reset_data();
        self.after_reset();
    }
    /// `mj_step`, once.
    pub fn mj_step(&mut self) {
        self.data.step()
    }
    /// dm_control's `Physics.step(nstep)` (legacy_step, the default): assumes
    /// `mj_step1` quantities are current, finishes with `mj_step2`, runs the
    /// remaining `nstep - 1` full steps, then `mj_step1` so that position- and
    /// velocity-dependent fields match the new state. RK4 takes full steps.
    pub fn step(&mut self, nstep: usize) {
        if self.rk4 {
            for _ in 0..nstep {
                self.data.step();
            }
        } else {
            self.data.step2();
            for _ in 1..nstep {
                self.data.step();
            }
        }
        self.data.step1();
    }
}

fn row3(a: &[f64], i: usize) -> [f64; 3] {
    [a[3 * i], a[3 * i + 1], a[3 * i + 2]]
}

fn row9(a: &[f64], i: usize) -> [f64; 9] {
    let mut r = [0.0; 9];
    r.copy_from_slice(&a[9 * i..9 * i + 9]);
    r
}

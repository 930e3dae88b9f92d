//! A small, safe binding to the parts of MuJoCo 3.17's C API that the tasks use.
//!
//! [`Physics`] owns one `mjModel` and one `mjData`. Arrays are read through
//! pointers fetched once from `native/shim.c` (MuJoCo allocates them with the
//! structs, so they stay valid for the struct's lifetime); slices are cut with
//! the model's sizes. The step reproduces dm_control's `Physics.step` exactly
//! (its `legacy_step` path), and the reset helpers reproduce `Physics.reset` and
//! `after_reset`, so that trajectories match dm_control to rounding.

use std::ffi::{c_char, c_int, CString};
use std::ptr::NonNull;

/// MuJoCo's `mjModel`, opaque (crate-visible for the renderer's C calls).
#[repr(C)]
pub(crate) struct MjModel {
    _private: [u8; 0],
}
/// MuJoCo's `mjData`, opaque.
#[repr(C)]
pub(crate) struct MjData {
    _private: [u8; 0],
}

#[repr(C)]
struct ModelView {
    nq: c_int,
    nv: c_int,
    nu: c_int,
    na: c_int,
    nbody: c_int,
    njnt: c_int,
    ngeom: c_int,
    nsite: c_int,
    nsensor: c_int,
    nsensordata: c_int,
    nmocap: c_int,
    integrator: c_int,
    timestep: f64,
    jnt_type: *mut c_int,
    jnt_qposadr: *mut c_int,
    jnt_dofadr: *mut c_int,
    jnt_limited: *mut u8,
    jnt_range: *mut f64,
    actuator_ctrllimited: *mut u8,
    actuator_ctrlrange: *mut f64,
    geom_size: *mut f64,
    site_size: *mut f64,
    dof_damping: *mut f64,
    sensor_adr: *mut c_int,
    sensor_dim: *mut c_int,
    body_mass: *mut f64,
    site_rgba: *mut f32,
}

#[repr(C)]
struct DataView {
    qpos: *mut f64,
    qvel: *mut f64,
    qacc_warmstart: *mut f64,
    ctrl: *mut f64,
    act: *mut f64,
    xpos: *mut f64,
    xmat: *mut f64,
    xquat: *mut f64,
    geom_xpos: *mut f64,
    geom_xmat: *mut f64,
    site_xpos: *mut f64,
    site_xmat: *mut f64,
    subtree_com: *mut f64,
    subtree_linvel: *mut f64,
    cvel: *mut f64,
    sensordata: *mut f64,
}

extern "C" {
    fn mlrl_install_handlers();
    fn mlrl_warning_count() -> c_int;
    fn mlrl_load_xml(
        xml: *const c_char,
        xml_len: c_int,
        n: c_int,
        names: *const *const c_char,
        bufs: *const *const c_char,
        lens: *const c_int,
        err: *mut c_char,
        err_len: c_int,
    ) -> *mut MjModel;
    fn mlrl_model_view(m: *const MjModel, v: *mut ModelView);
    fn mlrl_data_view(d: *const MjData, v: *mut DataView);
    fn mlrl_ncon(d: *const MjData) -> c_int;
    fn mlrl_time(d: *const MjData) -> f64;
    fn mlrl_set_time(d: *mut MjData, t: f64);
    fn mlrl_contact_geoms(d: *const MjData, i: c_int, g1: *mut c_int, g2: *mut c_int);
    fn mlrl_state_size(m: *const MjModel) -> c_int;
    fn mlrl_get_state(m: *const MjModel, d: *const MjData, s: *mut f64);
    fn mlrl_set_state(m: *const MjModel, d: *mut MjData, s: *const f64);
    fn mlrl_forward_without_actuation(m: *mut MjModel, d: *mut MjData);
    fn mlrl_name2id(m: *const MjModel, kind: c_int, name: *const c_char) -> c_int;
    fn mlrl_rk4() -> c_int;
    fn mlrl_data_warnings(d: *const MjData) -> c_int;

    fn mj_makeData(m: *const MjModel) -> *mut MjData;
    fn mj_deleteData(d: *mut MjData);
    fn mj_deleteModel(m: *mut MjModel);
    fn mj_resetData(m: *const MjModel, d: *mut MjData);
    fn mj_step(m: *const MjModel, d: *mut MjData);
    fn mj_step1(m: *const MjModel, d: *mut MjData);
    fn mj_step2(m: *const MjModel, d: *mut MjData);
    fn mj_forward(m: *const MjModel, d: *mut MjData);
}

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

/// MuJoCo joint types (`mjtJoint`).
pub const JNT_FREE: i32 = 0;
pub const JNT_BALL: i32 = 1;
pub const JNT_SLIDE: i32 = 2;
pub const JNT_HINGE: i32 = 3;

/// A compiled model and its simulation data. Not shared between threads; it can
/// move to another thread (`Send`), as MuJoCo allows.
pub struct Physics {
    model: NonNull<MjModel>,
    data: NonNull<MjData>,
    m: ModelView,
    d: DataView,
    rk4: bool,
}

// SAFETY: MuJoCo's model and data have no thread affinity; `Physics` owns both
// exclusively and all access goes through `&self`/`&mut self`.
unsafe impl Send for Physics {}

impl Drop for Physics {
    fn drop(&mut self) {
        // SAFETY: both pointers came from MuJoCo's allocators and are freed once.
        unsafe {
            mj_deleteData(self.data.as_ptr());
            mj_deleteModel(self.model.as_ptr());
        }
    }
}

/// Number of MuJoCo warnings raised in this process so far (divergence, bad qacc,
/// contact buffer full, ...). They are also printed to stderr.
pub fn warning_count() -> usize {
    // SAFETY: reads a C int.
    unsafe { mlrl_warning_count() as usize }
}

macro_rules! slice_fields {
    ($($(#[$doc:meta])* $name:ident, $name_mut:ident, $view:ident . $field:ident, $len:expr;)*) => {$(
        $(#[$doc])*
        pub fn $name(&self) -> &[f64] {
            // SAFETY: MuJoCo allocated this array with length `$len` for the
            // lifetime of the struct; `&self` keeps it alive and unaliased by writes.
            unsafe { std::slice::from_raw_parts(self.$view.$field, $len(self)) }
        }
        $(#[$doc])*
        pub fn $name_mut(&mut self) -> &mut [f64] {
            // SAFETY: as above, and `&mut self` makes the access exclusive.
            unsafe { std::slice::from_raw_parts_mut(self.$view.$field, $len(self)) }
        }
    )*};
}

impl Physics {
    /// Compiles MJCF from a string with named assets (for `<include file=...>`),
    /// like `mujoco.MjModel.from_xml_string(xml, assets)`.
    pub fn from_xml(xml: &str, assets: &[(String, Vec<u8>)]) -> Result<Physics, String> {
        // SAFETY: installs C function pointers; idempotent.
        unsafe { mlrl_install_handlers() };
        let names: Vec<CString> = assets
            .iter()
            .map(|(n, _)| CString::new(n.as_str()).map_err(|e| e.to_string()))
            .collect::<Result<_, _>>()?;
        let name_ptrs: Vec<*const c_char> = names.iter().map(|n| n.as_ptr()).collect();
        let buf_ptrs: Vec<*const c_char> = assets.iter().map(|(_, b)| b.as_ptr().cast()).collect();
        let lens: Vec<c_int> = assets.iter().map(|(_, b)| b.len() as c_int).collect();
        let mut err = vec![0u8; 1024];
        // SAFETY: all pointers are valid for the call; MuJoCo copies the buffers.
        let model = unsafe {
            mlrl_load_xml(
                xml.as_ptr().cast(),
                xml.len() as c_int,
                assets.len() as c_int,
                name_ptrs.as_ptr(),
                buf_ptrs.as_ptr(),
                lens.as_ptr(),
                err.as_mut_ptr().cast(),
                err.len() as c_int,
            )
        };
        let Some(model) = NonNull::new(model) else {
            let end = err.iter().position(|&b| b == 0).unwrap_or(err.len());
            return Err(String::from_utf8_lossy(&err[..end]).into_owned());
        };
        // SAFETY: `model` is a valid compiled model.
        let data = NonNull::new(unsafe { mj_makeData(model.as_ptr()) })
            .ok_or_else(|| "mj_makeData failed (out of memory?)".to_string())?;
        // SAFETY: the views are plain structs filled by the shim from valid structs.
        let (m, d) = unsafe {
            let mut m = std::mem::zeroed::<ModelView>();
            let mut d = std::mem::zeroed::<DataView>();
            mlrl_model_view(model.as_ptr(), &mut m);
            mlrl_data_view(data.as_ptr(), &mut d);
            (m, d)
        };
        // SAFETY: reads a constant.
        let rk4 = m.integrator == unsafe { mlrl_rk4() };
        Ok(Physics {
            model,
            data,
            m,
            d,
            rk4,
        })
    }

    // ---- sizes ----
    pub fn nq(&self) -> usize {
        self.m.nq as usize
    }
    pub fn nv(&self) -> usize {
        self.m.nv as usize
    }
    pub fn nu(&self) -> usize {
        self.m.nu as usize
    }
    pub fn na(&self) -> usize {
        self.m.na as usize
    }
    pub fn nbody(&self) -> usize {
        self.m.nbody as usize
    }
    pub fn njnt(&self) -> usize {
        self.m.njnt as usize
    }
    pub fn ngeom(&self) -> usize {
        self.m.ngeom as usize
    }
    pub fn nsite(&self) -> usize {
        self.m.nsite as usize
    }
    pub fn nsensordata(&self) -> usize {
        self.m.nsensordata as usize
    }
    fn nbody3(&self) -> usize {
        3 * self.nbody()
    }
    fn nbody4(&self) -> usize {
        4 * self.nbody()
    }
    fn nbody6(&self) -> usize {
        6 * self.nbody()
    }
    fn nbody9(&self) -> usize {
        9 * self.nbody()
    }
    fn ngeom3(&self) -> usize {
        3 * self.ngeom()
    }
    fn ngeom9(&self) -> usize {
        9 * self.ngeom()
    }
    fn nsite3(&self) -> usize {
        3 * self.nsite()
    }
    fn nsite9(&self) -> usize {
        9 * self.nsite()
    }
    fn nu2(&self) -> usize {
        2 * self.nu()
    }
    fn njnt2(&self) -> usize {
        2 * self.njnt()
    }

    /// The physics timestep (`opt.timestep`), seconds.
    pub fn timestep(&self) -> f64 {
        self.m.timestep
    }

    slice_fields! {
        /// Generalised positions (nq).
        qpos, qpos_mut, d.qpos, Self::nq;
        /// Generalised velocities (nv).
        qvel, qvel_mut, d.qvel, Self::nv;
        /// Warm start of the constraint solver (nv); part of the integration state.
        qacc_warmstart, qacc_warmstart_mut, d.qacc_warmstart, Self::nv;
        /// Controls (nu).
        ctrl, ctrl_mut, d.ctrl, Self::nu;
        /// Actuator activations (na).
        act, act_mut, d.act, Self::na;
        /// Body frame positions (nbody x 3).
        xpos_all, xpos_all_mut, d.xpos, Self::nbody3;
        /// Body frame orientations, row-major (nbody x 9).
        xmat_all, xmat_all_mut, d.xmat, Self::nbody9;
        /// Body frame quaternions (nbody x 4).
        xquat_all, xquat_all_mut, d.xquat, Self::nbody4;
        /// Geom positions (ngeom x 3).
        geom_xpos_all, geom_xpos_all_mut, d.geom_xpos, Self::ngeom3;
        /// Geom orientations (ngeom x 9).
        geom_xmat_all, geom_xmat_all_mut, d.geom_xmat, Self::ngeom9;
        /// Site positions (nsite x 3).
        site_xpos_all, site_xpos_all_mut, d.site_xpos, Self::nsite3;
        /// Site orientations (nsite x 9).
        site_xmat_all, site_xmat_all_mut, d.site_xmat, Self::nsite9;
        /// Centre of mass of each body's subtree (nbody x 3).
        subtree_com_all, subtree_com_all_mut, d.subtree_com, Self::nbody3;
        /// Linear velocity of each subtree's centre of mass (nbody x 3).
        subtree_linvel_all, subtree_linvel_all_mut, d.subtree_linvel, Self::nbody3;
        /// Com-based body velocities, rotation then translation (nbody x 6).
        cvel_all, cvel_all_mut, d.cvel, Self::nbody6;
        /// All sensor readings (nsensordata).
        sensordata, sensordata_mut, d.sensordata, Self::nsensordata;
        /// Joint ranges (njnt x 2). A model field.
        jnt_range_all, jnt_range_all_mut, m.jnt_range, Self::njnt2;
        /// Actuator control ranges (nu x 2). A model field.
        actuator_ctrlrange_all, actuator_ctrlrange_all_mut, m.actuator_ctrlrange, Self::nu2;
        /// Dof damping (nv). A model field.
        dof_damping, dof_damping_mut, m.dof_damping, Self::nv;
        /// Geom sizes (ngeom x 3). A model field.
        geom_size_all, geom_size_all_mut, m.geom_size, Self::ngeom3;
        /// Site sizes (nsite x 3). A model field.
        site_size_all, site_size_all_mut, m.site_size, Self::nsite3;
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
        // SAFETY: model array of length 4 * nsite; `&mut self` makes it exclusive.
        unsafe { std::slice::from_raw_parts_mut(self.m.site_rgba, 4 * self.nsite()) }
    }
    pub fn jnt_range(&self, joint: usize) -> [f64; 2] {
        let r = self.jnt_range_all();
        [r[2 * joint], r[2 * joint + 1]]
    }

    fn int_field(&self, ptr: *const c_int, len: usize, i: usize) -> i32 {
        assert!(i < len, "index {i} out of range {len}");
        // SAFETY: `ptr` is a MuJoCo model array of length `len`; `i < len`.
        unsafe { *ptr.add(i) }
    }
    pub fn jnt_type(&self, joint: usize) -> i32 {
        self.int_field(self.m.jnt_type, self.njnt(), joint)
    }
    pub fn jnt_qposadr(&self, joint: usize) -> usize {
        self.int_field(self.m.jnt_qposadr, self.njnt(), joint) as usize
    }
    pub fn jnt_dofadr(&self, joint: usize) -> usize {
        self.int_field(self.m.jnt_dofadr, self.njnt(), joint) as usize
    }
    pub fn jnt_limited(&self, joint: usize) -> bool {
        assert!(joint < self.njnt());
        // SAFETY: model array of length njnt.
        unsafe { *self.m.jnt_limited.add(joint) != 0 }
    }
    pub fn actuator_ctrllimited(&self, actuator: usize) -> bool {
        assert!(actuator < self.nu());
        // SAFETY: model array of length nu.
        unsafe { *self.m.actuator_ctrllimited.add(actuator) != 0 }
    }
    /// The readings of one sensor (its `sensor_dim` values).
    pub fn sensor(&self, sensor: usize) -> &[f64] {
        let n = self.m.nsensor as usize;
        let adr = self.int_field(self.m.sensor_adr, n, sensor) as usize;
        let dim = self.int_field(self.m.sensor_dim, n, sensor) as usize;
        &self.sensordata()[adr..adr + dim]
    }

    /// The id of a named object, or an error naming it.
    pub fn id(&self, kind: Obj, name: &str) -> Result<usize, String> {
        let c = CString::new(name).map_err(|e| e.to_string())?;
        // SAFETY: valid model and NUL-terminated name.
        let id = unsafe { mlrl_name2id(self.model.as_ptr(), kind as c_int, c.as_ptr()) };
        if id < 0 {
            Err(format!("the model has no {kind:?} named {name:?}"))
        } else {
            Ok(id as usize)
        }
    }

    /// MuJoCo warnings raised on this data so far (unstable simulation, contact
    /// buffer full, ...); dm_control treats any new one as a `PhysicsError`.
    pub fn warnings(&self) -> u64 {
        // SAFETY: valid data.
        unsafe { mlrl_data_warnings(self.data.as_ptr()) as u64 }
    }

    /// The raw model and data, for the renderer's C calls (`render.rs`).
    pub(crate) fn raw(&mut self) -> (*mut MjModel, *mut MjData) {
        (self.model.as_ptr(), self.data.as_ptr())
    }
    pub(crate) fn raw_model(&self) -> *const MjModel {
        self.model.as_ptr()
    }

    // ---- contacts, time ----
    pub fn ncon(&self) -> usize {
        // SAFETY: valid data.
        unsafe { mlrl_ncon(self.data.as_ptr()) as usize }
    }
    /// The two geoms of contact `i` (< ncon).
    pub fn contact_geoms(&self, i: usize) -> (usize, usize) {
        assert!(i < self.ncon());
        let (mut a, mut b) = (0, 0);
        // SAFETY: i < ncon.
        unsafe { mlrl_contact_geoms(self.data.as_ptr(), i as c_int, &mut a, &mut b) };
        (a as usize, b as usize)
    }
    pub fn time(&self) -> f64 {
        // SAFETY: valid data.
        unsafe { mlrl_time(self.data.as_ptr()) }
    }
    pub fn set_time(&mut self, t: f64) {
        // SAFETY: valid data, exclusive access.
        unsafe { mlrl_set_time(self.data.as_ptr(), t) }
    }

    // ---- state ----
    /// Length of the `mjSTATE_INTEGRATION` state vector.
    pub fn state_size(&self) -> usize {
        // SAFETY: valid model.
        unsafe { mlrl_state_size(self.model.as_ptr()) as usize }
    }
    /// `mj_getState(mjSTATE_INTEGRATION)`.
    pub fn state(&self) -> Vec<f64> {
        let mut s = vec![0.0; self.state_size()];
        // SAFETY: `s` has the size MuJoCo asks for.
        unsafe { mlrl_get_state(self.model.as_ptr(), self.data.as_ptr(), s.as_mut_ptr()) };
        s
    }
    /// Writes the state into `out`, which must have length `state_size()`.
    pub fn state_into(&self, out: &mut [f64]) {
        assert_eq!(out.len(), self.state_size());
        // SAFETY: `out` has the size MuJoCo asks for.
        unsafe { mlrl_get_state(self.model.as_ptr(), self.data.as_ptr(), out.as_mut_ptr()) };
    }
    /// `mj_setState(mjSTATE_INTEGRATION)`; `state` must have length `state_size()`.
    pub fn set_state(&mut self, state: &[f64]) {
        assert_eq!(state.len(), self.state_size());
        // SAFETY: `state` has the size MuJoCo reads.
        unsafe { mlrl_set_state(self.model.as_ptr(), self.data.as_ptr(), state.as_ptr()) };
    }

    // ---- dynamics ----
    /// `mj_resetData`.
    pub fn reset_data(&mut self) {
        // SAFETY: valid model and data, exclusive access.
        unsafe { mj_resetData(self.model.as_ptr(), self.data.as_ptr()) }
    }
    /// `mj_forward`.
    pub fn forward(&mut self) {
        // SAFETY: valid model and data, exclusive access.
        unsafe { mj_forward(self.model.as_ptr(), self.data.as_ptr()) }
    }
    /// `mj_forward` with actuation disabled: dm_control's `Physics.after_reset`.
    pub fn after_reset(&mut self) {
        // SAFETY: valid model and data, exclusive access; the flag is restored.
        unsafe { mlrl_forward_without_actuation(self.model.as_ptr(), self.data.as_ptr()) }
    }
    /// dm_control's `Physics.reset()`: `mj_resetData`, then `after_reset`.
    pub fn reset(&mut self) {
        self.reset_data();
        self.after_reset();
    }
    /// `mj_step`, once.
    pub fn mj_step(&mut self) {
        // SAFETY: valid model and data, exclusive access.
        unsafe { mj_step(self.model.as_ptr(), self.data.as_ptr()) }
    }
    /// dm_control's `Physics.step(nstep)` (legacy_step, the default): assumes
    /// `mj_step1` quantities are current, finishes with `mj_step2`, runs the
    /// remaining `nstep - 1` full steps, then `mj_step1` so that position- and
    /// velocity-dependent fields match the new state. RK4 takes full steps.
    pub fn step(&mut self, nstep: usize) {
        let (m, d) = (self.model.as_ptr(), self.data.as_ptr());
        // SAFETY: valid model and data, exclusive access.
        unsafe {
            if self.rk4 {
                for _ in 0..nstep {
                    mj_step(m, d);
                }
            } else {
                mj_step2(m, d);
                for _ in 1..nstep {
                    mj_step(m, d);
                }
            }
            mj_step1(m, d);
        }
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

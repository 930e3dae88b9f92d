// A thin C layer over MuJoCo 3.17's C API for the Rust binding in src/mujoco.rs.
// It exists so that Rust never mirrors MuJoCo's large struct layouts: it reads
// sizes and array pointers once through these functions (the arrays of mjModel
// and mjData live as long as the structs), and it wraps VFS loading and error
// handling. No behaviour of MuJoCo is changed here.
#include <stdio.h>
#include <string.h>
#include <mujoco/mujoco.h>

// --- errors and warnings ---------------------------------------------------------
// MuJoCo's default error handler calls exit(); its warnings go to stdout, where they
// would corrupt JSON output. Errors are printed to stderr and abort the process (an
// mju_error is a MuJoCo bug or out-of-memory, not bad user input); warnings go to
// stderr and are counted.
static int g_warnings = 0;
static void on_warning(const char* msg) {
  g_warnings++;
  fprintf(stderr, "mujoco warning: %s\n", msg);
}
static void on_error(const char* msg) {
  fprintf(stderr, "mujoco error: %s\n", msg);
  fflush(stderr);
  abort();
}
void mlrl_install_handlers(void) {
  mju_user_warning = on_warning;
  mju_user_error = on_error;
}
int mlrl_warning_count(void) { return g_warnings; }

// --- loading -----------------------------------------------------------------------
// Compiles the MJCF `xml` (named "model.xml" in a fresh VFS) together with `n` assets
// given by name and contents, like mujoco.MjModel.from_xml_string(xml, assets).
mjModel* mlrl_load_xml(const char* xml, int xml_len, int n, const char** names,
                       const char** bufs, const int* lens, char* err, int err_len) {
  mjVFS vfs;
  mj_defaultVFS(&vfs);
  mjModel* m = NULL;
  if (mj_addBufferVFS(&vfs, "model.xml", xml, xml_len) != 0) {
    snprintf(err, err_len, "could not add the model to the VFS");
    goto done;
  }
  for (int i = 0; i < n; i++) {
    if (mj_addBufferVFS(&vfs, names[i], bufs[i], lens[i]) != 0) {
      snprintf(err, err_len, "could not add asset %s to the VFS", names[i]);
      goto done;
    }
  }
  m = mj_loadXML("model.xml", &vfs, err, err_len);
done:
  mj_deleteVFS(&vfs);
  return m;
}

// --- layout --------------------------------------------------------------------------
typedef struct {
  int nq, nv, nu, na, nbody, njnt, ngeom, nsite, nsensor, nsensordata, nmocap;
  int integrator;  // mjtIntegrator
  mjtNum timestep;
  int* jnt_type;
  int* jnt_qposadr;
  int* jnt_dofadr;
  mjtBool* jnt_limited;
  mjtNum* jnt_range;
  mjtBool* actuator_ctrllimited;
  mjtNum* actuator_ctrlrange;
  mjtNum* geom_size;
  mjtNum* site_size;
  mjtNum* dof_damping;
  int* sensor_adr;
  int* sensor_dim;
  mjtNum* body_mass;
  float* site_rgba;
} MlrlModelView;

void mlrl_model_view(const mjModel* m, MlrlModelView* v) {
  v->nq = m->nq; v->nv = m->nv; v->nu = m->nu; v->na = m->na;
  v->nbody = m->nbody; v->njnt = m->njnt; v->ngeom = m->ngeom; v->nsite = m->nsite;
  v->nsensor = m->nsensor; v->nsensordata = m->nsensordata; v->nmocap = m->nmocap;
  v->integrator = m->opt.integrator;
  v->timestep = m->opt.timestep;
  v->jnt_type = m->jnt_type;
  v->jnt_qposadr = m->jnt_qposadr;
  v->jnt_dofadr = m->jnt_dofadr;
  v->jnt_limited = m->jnt_limited;
  v->jnt_range = m->jnt_range;
  v->actuator_ctrllimited = m->actuator_ctrllimited;
  v->actuator_ctrlrange = m->actuator_ctrlrange;
  v->geom_size = m->geom_size;
  v->site_size = m->site_size;
  v->dof_damping = m->dof_damping;
  v->sensor_adr = m->sensor_adr;
  v->sensor_dim = m->sensor_dim;
  v->body_mass = m->body_mass;
  v->site_rgba = m->site_rgba;
}

typedef struct {
  mjtNum* qpos;
  mjtNum* qvel;
  mjtNum* qacc_warmstart;
  mjtNum* ctrl;
  mjtNum* act;
  mjtNum* xpos;
  mjtNum* xmat;
  mjtNum* xquat;
  mjtNum* geom_xpos;
  mjtNum* geom_xmat;
  mjtNum* site_xpos;
  mjtNum* site_xmat;
  mjtNum* subtree_com;
  mjtNum* subtree_linvel;
  mjtNum* cvel;
  mjtNum* sensordata;
} MlrlDataView;

void mlrl_data_view(const mjData* d, MlrlDataView* v) {
  v->qpos = d->qpos; v->qvel = d->qvel; v->qacc_warmstart = d->qacc_warmstart;
  v->ctrl = d->ctrl; v->act = d->act;
  v->xpos = d->xpos; v->xmat = d->xmat; v->xquat = d->xquat;
  v->geom_xpos = d->geom_xpos; v->geom_xmat = d->geom_xmat;
  v->site_xpos = d->site_xpos; v->site_xmat = d->site_xmat;
  v->subtree_com = d->subtree_com; v->subtree_linvel = d->subtree_linvel;
  v->cvel = d->cvel; v->sensordata = d->sensordata;
}

int mlrl_ncon(const mjData* d) { return d->ncon; }
mjtNum mlrl_time(const mjData* d) { return d->time; }
void mlrl_set_time(mjData* d, mjtNum t) { d->time = t; }

// Geom ids of contact i (geom[0], geom[1]).
void mlrl_contact_geoms(const mjData* d, int i, int* g1, int* g2) {
  *g1 = d->contact[i].geom[0];
  *g2 = d->contact[i].geom[1];
}

// --- state ----------------------------------------------------------------------------
int mlrl_state_size(const mjModel* m) { return mj_stateSize(m, mjSTATE_INTEGRATION); }
void mlrl_get_state(const mjModel* m, const mjData* d, mjtNum* s) {
  mj_getState(m, d, s, mjSTATE_INTEGRATION);
}
void mlrl_set_state(const mjModel* m, mjData* d, const mjtNum* s) {
  mj_setState(m, d, s, mjSTATE_INTEGRATION);
}

// mj_forward with actuation disabled, as dm_control's Physics.reset/after_reset do.
void mlrl_forward_without_actuation(mjModel* m, mjData* d) {
  int old = m->opt.disableflags;
  m->opt.disableflags = old | mjDSBL_ACTUATION;
  mj_forward(m, d);
  m->opt.disableflags = old;
}

// --- names ---------------------------------------------------------------------------
// kind: 0 body, 1 joint, 2 geom, 3 site, 4 sensor, 5 actuator.
int mlrl_name2id(const mjModel* m, int kind, const char* name) {
  static const int types[] = {mjOBJ_BODY, mjOBJ_JOINT, mjOBJ_GEOM,
                              mjOBJ_SITE, mjOBJ_SENSOR, mjOBJ_ACTUATOR};
  if (kind < 0 || kind > 5) return -1;
  return mj_name2id(m, types[kind], name);
}

int mlrl_rk4(void) { return mjINT_RK4; }

// Total count of MuJoCo warnings raised on this data (mjData.warning[*].number):
// dm_control raises PhysicsError when it grows during a step.
int mlrl_data_warnings(const mjData* d) {
  int n = 0;
  for (int i = 0; i < mjNWARNING; i++) n += d->warning[i].number;
  return n;
}

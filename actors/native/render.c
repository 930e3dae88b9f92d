// Offscreen rendering of MuJoCo scenes, headless, through EGL: the C half of
// src/render.rs. One renderer = one EGL context (OpenGL, no surface) + one
// mjvScene + one mjrContext whose offscreen framebuffer has the requested size.
// MuJoCo renders into that framebuffer object, so no EGL surface is needed
// (EGL_KHR_surfaceless_context).
//
// Threads: an EGL context is current on at most one thread at a time, so a
// renderer must be created, used and freed on one thread. Every call makes the
// renderer's own context current first, so several renderers may share a thread.
//
// Errors: every failure we can detect (no EGL display, no config, no context,
// a size over the GL limits, an unknown camera) returns an error message and
// leaves the process running. MuJoCo's own mju_error (inside mjr_makeContext)
// still aborts through the handler in shim.c; the checks here rule out the
// causes it reports (no current context, too old a GL, too large a buffer).
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <pthread.h>
#include <EGL/egl.h>
#include <EGL/eglext.h>
#include <mujoco/mujoco.h>

// OpenGL enums we read (from GL/glcorearb.h); GL functions are looked up through
// eglGetProcAddress, so nothing links libGL or libOpenGL.
#define MLRL_GL_VENDOR 0x1F00
#define MLRL_GL_RENDERER 0x1F01
#define MLRL_GL_VERSION 0x1F02
#define MLRL_GL_MAX_VIEWPORT_DIMS 0x0D3A
#define MLRL_GL_MAX_RENDERBUFFER_SIZE 0x84E8
typedef const unsigned char* (*GetStringFn)(unsigned int);
typedef void (*GetIntegervFn)(unsigned int, int*);

// Larger frames than this are refused before any allocation: a rater sees
// 320x240, and an 8192^2 buffer with 4x multisampling is already ~2 GB.
#define MLRL_MAX_SIDE 8192

typedef struct MlrlRenderer {
  EGLContext egl;
  mjvScene scene;
  mjvOption option;
  mjvCamera camera;
  mjvPerturb perturb;
  mjrContext con;
  int width, height;
  char info[256];  // which EGL path and GL renderer this renderer runs on
} MlrlRenderer;

// --- one EGL display per process -----------------------------------------------
// Initialised once, never terminated (eglTerminate would invalidate every
// context in the process).
static pthread_once_t g_display_once = PTHREAD_ONCE_INIT;
static EGLDisplay g_display = EGL_NO_DISPLAY;
static char g_display_path[96] = "";
static char g_display_error[256] = "";

static int try_display(EGLDisplay d, const char* path) {
  if (d == EGL_NO_DISPLAY) return 0;
  EGLint major = 0, minor = 0;
  if (!eglInitialize(d, &major, &minor)) return 0;
  g_display = d;
  snprintf(g_display_path, sizeof g_display_path, "EGL %d.%d, %s", major, minor, path);
  return 1;
}

// Order: the device platform (dm_control's path: a GPU when the EGL vendor has
// one, Mesa's software device otherwise), Mesa's surfaceless platform, then the
// default display.
static void open_display(void) {
  const char* ext = eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS);
  PFNEGLGETPLATFORMDISPLAYEXTPROC get_platform_display =
      (PFNEGLGETPLATFORMDISPLAYEXTPROC)eglGetProcAddress("eglGetPlatformDisplayEXT");
  if (ext && get_platform_display && strstr(ext, "EGL_EXT_platform_device")) {
    PFNEGLQUERYDEVICESEXTPROC query_devices =
        (PFNEGLQUERYDEVICESEXTPROC)eglGetProcAddress("eglQueryDevicesEXT");
    EGLDeviceEXT devices[16];
    EGLint n = 0;
    if (query_devices && query_devices(16, devices, &n)) {
      for (EGLint i = 0; i < n; i++) {
        char path[64];
        snprintf(path, sizeof path, "device platform (device %d of %d)", i, n);
        if (try_display(get_platform_display(EGL_PLATFORM_DEVICE_EXT, devices[i], NULL), path))
          return;
      }
    }
  }
  if (ext && get_platform_display && strstr(ext, "EGL_MESA_platform_surfaceless")) {
    if (try_display(get_platform_display(EGL_PLATFORM_SURFACELESS_MESA, EGL_DEFAULT_DISPLAY, NULL),
                    "Mesa surfaceless platform"))
      return;
  }
  if (try_display(eglGetDisplay(EGL_DEFAULT_DISPLAY), "default display")) return;
  snprintf(g_display_error, sizeof g_display_error,
           "no EGL display could be initialised (last EGL error 0x%x); on Debian: "
           "apt-get install libegl1 libgl1-mesa-dri",
           eglGetError());
}

static int make_current(const MlrlRenderer* r, char* err, int err_len) {
  if (eglGetCurrentContext() == r->egl) return 0;
  if (!eglMakeCurrent(g_display, EGL_NO_SURFACE, EGL_NO_SURFACE, r->egl)) {
    snprintf(err, err_len,
             "eglMakeCurrent failed (EGL error 0x%x): a renderer is bound to the thread "
             "that created it",
             eglGetError());
    return -1;
  }
  return 0;
}

// dm_control's _estimate_max_renderable_geoms, at least 1000 (its MjvScene).
static int max_geom(const mjModel* m) {
  int frames = m->nbody;
  if (m->ngeom > frames) frames = m->ngeom;
  if (m->nsite > frames) frames = m->nsite;
  if (m->ncam > frames) frames = m->ncam;
  if (m->nlight > frames) frames = m->nlight;
  int n = 3 * frames + 4 * m->ngeom + 3 * m->nbody + m->nsite + m->ntendon + m->njnt + m->nu +
          m->nskin + m->ncam + m->nlight;
  return n > 1000 ? n : 1000;
}

static void destroy_egl(MlrlRenderer* r) {
  if (eglGetCurrentContext() == r->egl)
    eglMakeCurrent(g_display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
  eglDestroyContext(g_display, r->egl);
}

MlrlRenderer* mlrl_renderer_new(const mjModel* m, int width, int height, char* err,
                                int err_len) {
  if (width < 1 || height < 1 || width > MLRL_MAX_SIDE || height > MLRL_MAX_SIDE) {
    snprintf(err, err_len, "frame size %dx%d: each side must be in 1..=%d", width, height,
             MLRL_MAX_SIDE);
    return NULL;
  }
  pthread_once(&g_display_once, open_display);
  if (g_display == EGL_NO_DISPLAY) {
    snprintf(err, err_len, "%s", g_display_error);
    return NULL;
  }
  static const EGLint attributes[] = {
      EGL_RED_SIZE,          8,  EGL_GREEN_SIZE,      8,
      EGL_BLUE_SIZE,         8,  EGL_ALPHA_SIZE,      8,
      EGL_DEPTH_SIZE,        24, EGL_STENCIL_SIZE,    8,
      EGL_COLOR_BUFFER_TYPE, EGL_RGB_BUFFER,
      EGL_SURFACE_TYPE,      EGL_PBUFFER_BIT,
      EGL_RENDERABLE_TYPE,   EGL_OPENGL_BIT,
      EGL_NONE};  // dm_control's EGL_ATTRIBUTES
  EGLConfig config;
  EGLint n = 0;
  if (!eglChooseConfig(g_display, attributes, &config, 1, &n) || n < 1) {
    snprintf(err, err_len, "EGL has no RGBA8/depth24/stencil8 OpenGL config (EGL error 0x%x)",
             eglGetError());
    return NULL;
  }
  if (!eglBindAPI(EGL_OPENGL_API)) {
    snprintf(err, err_len, "EGL cannot bind the OpenGL API (EGL error 0x%x)", eglGetError());
    return NULL;
  }
  MlrlRenderer* r = calloc(1, sizeof *r);
  if (!r) {
    snprintf(err, err_len, "out of memory");
    return NULL;
  }
  r->width = width;
  r->height = height;
  r->egl = eglCreateContext(g_display, config, EGL_NO_CONTEXT, NULL);
  if (r->egl == EGL_NO_CONTEXT) {
    snprintf(err, err_len, "eglCreateContext failed (EGL error 0x%x)", eglGetError());
    free(r);
    return NULL;
  }
  if (make_current(r, err, err_len) != 0) {
    destroy_egl(r);
    free(r);
    return NULL;
  }
  // What mjr_makeContext would otherwise abort on: a context without a usable
  // GL, or a framebuffer larger than GL allows.
  GetStringFn get_string = (GetStringFn)eglGetProcAddress("glGetString");
  GetIntegervFn get_integerv = (GetIntegervFn)eglGetProcAddress("glGetIntegerv");
  const char* version = get_string ? (const char*)get_string(MLRL_GL_VERSION) : NULL;
  if (!get_integerv || !version) {
    snprintf(err, err_len, "the EGL context has no usable OpenGL");
    destroy_egl(r);
    free(r);
    return NULL;
  }
  int max_rb = 0, max_vp[2] = {0, 0};
  get_integerv(MLRL_GL_MAX_RENDERBUFFER_SIZE, &max_rb);
  get_integerv(MLRL_GL_MAX_VIEWPORT_DIMS, max_vp);
  if (width > max_rb || height > max_rb || width > max_vp[0] || height > max_vp[1]) {
    snprintf(err, err_len,
             "frame size %dx%d exceeds this OpenGL's limits (renderbuffer %d, viewport %dx%d)",
             width, height, max_rb, max_vp[0], max_vp[1]);
    destroy_egl(r);
    free(r);
    return NULL;
  }
  const char* renderer = (const char*)get_string(MLRL_GL_RENDERER);
  snprintf(r->info, sizeof r->info, "%s; OpenGL %s; %s", g_display_path, version,
           renderer ? renderer : "?");

  mjv_defaultOption(&r->option);
  mjv_defaultCamera(&r->camera);
  mjv_defaultPerturb(&r->perturb);
  mjv_defaultScene(&r->scene);
  mjv_makeScene(m, &r->scene, max_geom(m));
  mjr_defaultContext(&r->con);
  // The model's offscreen size (vis.global.offwidth/offheight, 640x480 in the
  // suite) is only the initial one: resize the buffer to exactly the frame.
  mjr_makeContext(m, &r->con, mjFONTSCALE_100);
  mjr_resizeOffscreen(width, height, &r->con);
  mjr_setBuffer(mjFB_OFFSCREEN, &r->con);
  if (r->con.currentBuffer != mjFB_OFFSCREEN) {
    snprintf(err, err_len, "MuJoCo could not select its offscreen framebuffer");
    mjr_freeContext(&r->con);
    mjv_freeScene(&r->scene);
    destroy_egl(r);
    free(r);
    return NULL;
  }
  return r;
}

const char* mlrl_renderer_info(const MlrlRenderer* r) { return r->info; }

// Renders camera `camera` (-1: MuJoCo's free camera, as dm_control's default;
// 0..ncam-1: the model's fixed cameras) for the current mjData (kinematics must
// be current: mj_forward or mj_step1 ran after the state was set) into `rgb`,
// width*height*3 bytes, rows top to bottom. Returns 0, or -1 with a message.
int mlrl_renderer_render(MlrlRenderer* r, const mjModel* m, mjData* d, int camera,
                         unsigned char* rgb, char* err, int err_len) {
  if (camera < -1 || camera >= m->ncam) {
    snprintf(err, err_len, "camera %d: the model has fixed cameras 0..%ld (or -1, the free camera)",
             camera, (long)m->ncam - 1);
    return -1;
  }
  if (make_current(r, err, err_len) != 0) return -1;
  if (camera == -1) {
    mjv_defaultFreeCamera(m, &r->camera);
  } else {
    r->camera.type = mjCAMERA_FIXED;
    r->camera.fixedcamid = camera;
  }
  mjrRect viewport = {0, 0, r->width, r->height};
  mjv_updateScene(m, d, &r->option, &r->perturb, &r->camera, mjCAT_ALL, &r->scene);
  mjr_render(viewport, &r->scene, &r->con);
  mjr_readPixels(rgb, NULL, viewport, &r->con);
  // OpenGL's first row is the bottom one: flip to top-down in place.
  size_t row = (size_t)r->width * 3;
  unsigned char* tmp = malloc(row);
  if (!tmp) {
    snprintf(err, err_len, "out of memory");
    return -1;
  }
  for (int y = 0; y < r->height / 2; y++) {
    unsigned char* a = rgb + (size_t)y * row;
    unsigned char* b = rgb + (size_t)(r->height - 1 - y) * row;
    memcpy(tmp, a, row);
    memcpy(a, b, row);
    memcpy(b, tmp, row);
  }
  free(tmp);
  return 0;
}

void mlrl_renderer_free(MlrlRenderer* r) {
  if (!r) return;
  char ignored[128];
  if (make_current(r, ignored, sizeof ignored) == 0) mjr_freeContext(&r->con);
  mjv_freeScene(&r->scene);
  destroy_egl(r);
  free(r);
}

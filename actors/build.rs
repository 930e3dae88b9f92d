//! Compiles native/render.c against MuJoCo's headers. They and libmujoco.so come
//! from the `mujoco==3.17.0` wheel, linked into $MLRL_MUJOCO_DIR (.deps/mujoco,
//! set in .cargo/config.toml) by scripts/setup.sh; the mujoco-rs crate links
//! libmujoco.so itself (MUJOCO_DYNAMIC_LINK_DIR). render.c also links libEGL (apt: libegl1, libegl-dev; Mesa's driver in
//! libgl1-mesa-dri). No libGL: MuJoCo loads its OpenGL functions itself, through
//! eglGetProcAddress, and render.c does the same. Binaries that never render
//! leave render.o out of the link, and with it libEGL (`--as-needed`).
use std::path::PathBuf;

fn main() {
    let dir = PathBuf::from(std::env::var("MLRL_MUJOCO_DIR").unwrap_or_else(|_| {
        panic!("MLRL_MUJOCO_DIR is not set: run scripts/setup.sh (it provisions .deps/mujoco)")
    }));
    let include = dir.join("include");
    let lib = dir.join("lib");
    assert!(
        include.join("mujoco/mujoco.h").exists() && lib.join("libmujoco.so").exists(),
        "no MuJoCo at {}: run scripts/setup.sh",
        dir.display()
    );
    cc::Build::new()
        .file("native/render.c")
        .include(&include)
        .warnings(true)
        .compile("mlrl_mujoco_shim");
    println!("cargo:rustc-link-lib=dylib=EGL");
    // So that this crate's own test binaries find libmujoco.so at run time.
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    println!("cargo:rerun-if-changed=native/render.c");
    println!("cargo:rerun-if-env-changed=MLRL_MUJOCO_DIR");
}

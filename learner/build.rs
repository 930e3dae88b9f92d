//! rpaths to libmujoco (.deps/mujoco/lib) and to libtorch (the venv's torch/lib,
//! through .deps/libtorch), so the learner binary and tests start without
//! LD_LIBRARY_PATH.
fn main() {
    if let Ok(dir) = std::env::var("MLRL_MUJOCO_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}/lib");
    }
    if let Ok(dir) = std::env::var("LIBTORCH") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}/lib");
    }
    println!("cargo:rerun-if-env-changed=MLRL_MUJOCO_DIR");
    println!("cargo:rerun-if-env-changed=LIBTORCH");
}

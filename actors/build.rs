//! An rpath to the folder of libmujoco.so (the `mujoco==3.17.0` wheel's, linked
//! into $MLRL_MUJOCO_DIR/lib, .deps/mujoco, by scripts/setup.sh), so that this
//! crate's own test binaries find it at run time. The mujoco-rs crate links it
//! (MUJOCO_DYNAMIC_LINK_DIR, the same folder, in .cargo/config.toml); its
//! renderer loads libEGL at run time (apt: libegl1; Mesa's driver in
//! libgl1-mesa-dri), so nothing here links EGL.
fn main() {
    if let Ok(dir) = std::env::var("MLRL_MUJOCO_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}/lib");
    }
    println!("cargo:rerun-if-env-changed=MLRL_MUJOCO_DIR");
}

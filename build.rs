//! Sets an rpath to .deps/mujoco/lib so `target/*/mlrl` and the tests find
//! libmujoco.so without LD_LIBRARY_PATH (the actors crate links it).
fn main() {
    if let Ok(dir) = std::env::var("MLRL_MUJOCO_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}/lib");
    }
    println!("cargo:rerun-if-env-changed=MLRL_MUJOCO_DIR");
}

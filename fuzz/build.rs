//! The fuzz binaries link libmujoco (through mlrl-raters → mlrl-actors):
//! an rpath to it, as the workspace's build.rs gives its binaries.
fn main() {
    if let Ok(dir) = std::env::var("MLRL_MUJOCO_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}/lib");
    }
    println!("cargo:rerun-if-env-changed=MLRL_MUJOCO_DIR");
}

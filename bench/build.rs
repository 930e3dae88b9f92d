//! rpaths to .deps/mujoco/lib (the actors crate links libmujoco) and to
//! libtorch's lib/ (the ipc bench links the learner crate), so the bench
//! binaries start without LD_LIBRARY_PATH.
fn main() {
    for var in ["MLRL_MUJOCO_DIR", "LIBTORCH"] {
        if let Ok(dir) = std::env::var(var) {
            println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}/lib");
        }
        println!("cargo:rerun-if-env-changed={var}");
    }
}

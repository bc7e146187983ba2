//! Puts the MuJoCo library folder (MUJOCO_DYNAMIC_LINK_DIR, set by .cargo/config.toml to the
//! folder tools/setup-mujoco.sh fills) into the rpath of every binary and test, so that they
//! run without LD_LIBRARY_PATH.

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        if !std::path::Path::new(&dir).join("libmujoco.so").exists() {
            println!(
                "cargo::warning=MuJoCo is not set up in {dir}: run tools/setup-mujoco.sh first"
            );
        }
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}

//! Records the compiler's version for the platform record of each run
//! (`platform.ron`, outside every hash).

fn main() {
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let version = std::process::Command::new(rustc)
        .arg("-V")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=AGMR_RUSTC_VERSION={version}");
    println!("cargo:rerun-if-changed=build.rs");
}

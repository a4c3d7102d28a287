//! Builds the emulated ZED 2's LD_PRELOAD shim (zed2/preload.c) as a shared library in OUT_DIR;
//! `firmware_stub zed2` embeds it and writes it out (see src/zed2/mod.rs).

use std::path::PathBuf;

fn main() {
    let src = "zed2/preload.c";
    println!("cargo:rerun-if-changed={src}");
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    let lib = out.join("libharvester_zed2_preload.so");
    let compiler = cc::Build::new().get_compiler();
    let status = compiler
        .to_command()
        .args([
            "-shared", "-fPIC", "-O2", "-Wall", "-Wextra", "-Werror", "-o",
        ])
        .arg(&lib)
        .arg(src)
        .args(["-ldl", "-lpthread"])
        .status()
        .expect("the C compiler runs");
    assert!(status.success(), "compiling {src} failed");
}

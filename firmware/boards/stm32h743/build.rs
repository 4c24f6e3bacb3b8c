//! Puts this board's `memory.x` on the linker search path and passes the linker scripts.
//!
//! The link arguments live here rather than in `.cargo/config.toml` so that any way of
//! invoking cargo (CI, IDEs, `cargo build` from elsewhere with `--manifest-path`) links
//! the same image.

use std::env;
use std::fs;
use std::path::PathBuf;

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").unwrap_or_default());
    if let Err(e) = fs::write(out.join("memory.x"), include_bytes!("memory.x")) {
        println!("cargo::error=cannot write memory.x to OUT_DIR: {e}");
        return;
    }
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=build.rs");
    // cortex-m-rt's link.x (includes memory.x), defmt's symbol table, and no page alignment
    // of sections (flash is not paged memory).
    println!("cargo:rustc-link-arg-bins=--nmagic");
    println!("cargo:rustc-link-arg-bins=-Tlink.x");
    println!("cargo:rustc-link-arg-bins=-Tdefmt.x");
}

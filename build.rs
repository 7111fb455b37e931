//! Generates the shipped models into `OUT_DIR` with the same Builder and options that produced the
//! committed copy in `generated/src/`; the test `tests/generated_fresh.rs` compares the two byte for byte.

use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=models");
    let models =
        PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default()).join("models");
    if let Err(e) = gnms_codegen::shipped::generate(&models, None) {
        // A build script reports failure through a non-zero exit; cargo shows this message.
        eprintln!("gnms build.rs: code generation failed: {e}");
        std::process::exit(1);
    }
}

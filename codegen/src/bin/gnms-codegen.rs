//! Regenerates the shipped models into a directory (the committed copy lives in `generated/src`):
//! `cargo run -p gnms-codegen --release -- generated/src`. Prints one JSON report line per model.

use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    let Some(out) = std::env::args_os().nth(1).map(PathBuf::from) else {
        eprintln!("usage: gnms-codegen OUT_DIR   (e.g. generated/src)");
        return ExitCode::FAILURE;
    };
    let models = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models");
    match gnms_codegen::shipped::generate(&models, Some(&out)) {
        Ok(reports) => {
            for r in reports {
                match serde_json::to_string(&r) {
                    Ok(line) => println!("{line}"),
                    Err(e) => eprintln!("report of {}: {e}", r.name),
                }
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

//! Regenerates the shipped models into a directory (the committed copy lives in `generated/src`):
//!
//! `cargo run -p gnms-codegen --release -- generated/src`
//!
//! For scaling measurements it also emits the dense synthetic model (not shipped):
//!
//! `cargo run -p gnms-codegen --release -- --synthetic NX NU LAYERS [--split S] [--seeding columns|chunks8|chunks16] DIR`
//!
//! and any robot model file (`--robot models/hyq.toml DIR`), to measure a robot before shipping it.
//!
//! One JSON report line per model goes to standard output.

use gnms_codegen::models::Synthetic;
use gnms_codegen::{Builder, Seeding, DEFAULT_SPLIT};
use std::path::PathBuf;
use std::process::ExitCode;

const USAGE: &str = "usage: gnms-codegen OUT_DIR
       gnms-codegen --synthetic NX NU LAYERS [--split S] [--seeding columns|chunks8|chunks16] OUT_DIR
       gnms-codegen --robot MODEL.toml OUT_DIR";

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = if args.first().map(String::as_str) == Some("--synthetic") {
        synthetic(&args[1..])
    } else if args.first().map(String::as_str) == Some("--robot") && args.len() == 3 {
        robot(&args[1], &args[2])
    } else if args.len() == 1 {
        let models = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models");
        gnms_codegen::shipped::generate(&models, Some(PathBuf::from(&args[0]).as_path()))
            .map_err(|e| e.to_string())
    } else {
        Err(USAGE.to_string())
    };
    match result {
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

fn synthetic(args: &[String]) -> Result<Vec<gnms_codegen::ModelReport>, String> {
    let num = |i: usize| -> Result<usize, String> {
        args.get(i)
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| USAGE.to_string())
    };
    let model = Synthetic {
        nx: num(0)?,
        nu: num(1)?,
        layers: num(2)?,
    };
    let mut split = DEFAULT_SPLIT;
    let mut seeding = Seeding::Chunks8;
    let mut out = None;
    let mut i = 3;
    while i < args.len() {
        match args[i].as_str() {
            "--split" => {
                split = num(i + 1)?;
                i += 2;
            }
            "--seeding" => {
                seeding = match args.get(i + 1).map(String::as_str) {
                    Some("columns") => Seeding::Columns,
                    Some("chunks8") => Seeding::Chunks8,
                    Some("chunks16") => Seeding::Chunks16,
                    _ => return Err(USAGE.to_string()),
                };
                i += 2;
            }
            dir => {
                out = Some(PathBuf::from(dir));
                i += 1;
            }
        }
    }
    let out = out.ok_or_else(|| USAGE.to_string())?;
    Builder::new()
        .model(model)
        .split(split)
        .seeding(seeding)
        .out_dir(out)
        .generate()
        .map_err(|e| e.to_string())
}

fn robot(file: &str, out: &str) -> Result<Vec<gnms_codegen::ModelReport>, String> {
    let robot =
        gnms_codegen::rbd::Robot::from_toml_file(file).map_err(|e| format!("{file}: {e}"))?;
    Builder::new()
        .model(robot)
        .out_dir(out)
        .generate()
        .map_err(|e| e.to_string())
}

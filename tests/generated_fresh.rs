//! The committed `generated/src/` is exactly what the Builder produces now: the root `build.rs` runs the
//! shipped Builder into `OUT_DIR`, and every file there must equal its copy byte for byte, and be
//! declared in `generated/src/lib.rs`.

use std::path::Path;

#[test]
fn committed_generated_code_is_fresh() {
    let out = Path::new(env!("OUT_DIR"));
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("generated/src");
    let lib = std::fs::read_to_string(committed.join("lib.rs")).expect("generated/src/lib.rs");
    let refresh = gnms::codegen::shipped::REFRESH_COMMAND;
    let mut files: Vec<_> = std::fs::read_dir(out)
        .expect("OUT_DIR of the root build script")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "rs"))
        .collect();
    files.sort();
    assert!(
        files.len() >= 2,
        "the build script generated nothing into {}",
        out.display()
    );
    let mut stale = Vec::new();
    for path in &files {
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        let fresh = std::fs::read(path).unwrap();
        match std::fs::read(committed.join(&name)) {
            Ok(old) if old == fresh => {}
            Ok(_) => stale.push(format!("generated/src/{name} differs")),
            Err(_) => stale.push(format!("generated/src/{name} is missing")),
        }
        let module = name.trim_end_matches(".rs");
        if !lib.contains(&format!("pub mod {module};")) {
            stale.push(format!("generated/src/lib.rs lacks `pub mod {module};`"));
        }
    }
    assert!(
        stale.is_empty(),
        "generated code is stale ({}).\nRefresh it with:\n    {refresh}\n",
        stale.join("; ")
    );
}

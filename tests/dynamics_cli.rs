//! `gnms dynamics` end to end: the states and torques of the Pinocchio fixtures go in as JSON through
//! the command line, and ABA, the mass matrix and RNEA that come out must equal Pinocchio's numbers
//! (written by tools/reference/pinocchio_fixtures.py, not by gnms).

use serde_json::{json, Value};
use std::process::Command;

fn fixture(name: &str) -> Value {
    let path = format!(
        "{}/tests/fixtures/pinocchio/{name}.json",
        env!("CARGO_MANIFEST_DIR")
    );
    serde_json::from_str(&std::fs::read_to_string(&path).expect(&path)).expect("fixture JSON")
}

fn rows(cases: &[Value], key: &str) -> Vec<Value> {
    cases.iter().map(|c| c[key].clone()).collect()
}

fn run_dynamics(args: &[&str], input: &Value) -> Result<Value, String> {
    // A directory per call (tests run in parallel), removed once the command has read it.
    static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("gnms-dynamics-cli-{}-{call}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let file = dir.join("input.json");
    std::fs::write(&file, input.to_string()).map_err(|e| e.to_string())?;
    let out = Command::new(env!("CARGO_BIN_EXE_gnms"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .arg("dynamics")
        .args(args)
        .arg("--input")
        .arg(&file)
        .args(["--json", "-"])
        .output()
        .map_err(|e| e.to_string());
    std::fs::remove_dir_all(&dir).ok();
    let out = out?;
    if !out.status.success() {
        return Err(String::from_utf8_lossy(&out.stderr).into_owned());
    }
    serde_json::from_slice(&out.stdout).map_err(|e| e.to_string())
}

fn assert_close(got: &Value, want: &Value, what: &str) {
    match (got, want) {
        (Value::Array(g), Value::Array(w)) => {
            assert_eq!(g.len(), w.len(), "{what}: lengths");
            for (i, (g, w)) in g.iter().zip(w).enumerate() {
                assert_close(g, w, &format!("{what}[{i}]"));
            }
        }
        _ => {
            let (g, w) = (got.as_f64().unwrap(), want.as_f64().unwrap());
            assert!(
                (g - w).abs() <= 1e-9 * w.abs().max(1.0),
                "{what}: gnms {g} vs Pinocchio {w}"
            );
        }
    }
}

fn compare_with_pinocchio(fixture_name: &str, args: &[&str]) {
    let fx = fixture(fixture_name);
    let cases = fx["cases"].as_array().unwrap();
    let input = json!({"q": rows(cases, "q"), "v": rows(cases, "v"), "tau": rows(cases, "tau")});
    let out = run_dynamics(args, &input).unwrap();
    assert_eq!(out["joint_names"], fx["joint_names"]);
    assert_close(&out["ddq"], &Value::Array(rows(cases, "aba")), "ddq");
    assert_close(
        &out["mass_matrix"],
        &Value::Array(rows(cases, "mass_matrix")),
        "mass_matrix",
    );
    // RNEA at the accelerations ABA produced gives back the torques that went in.
    assert_close(&out["rnea"], &Value::Array(rows(cases, "tau")), "rnea");
}

#[test]
fn hyq_free_flyer_urdf_matches_pinocchio() {
    compare_with_pinocchio("hyq_free_flyer", &["models/hyq.urdf", "--floating"]);
}

#[test]
fn hyq_fixed_base_matches_pinocchio() {
    compare_with_pinocchio("hyq_fixed", &["models/hyq.urdf"]);
}

#[test]
fn arm_matches_pinocchio() {
    compare_with_pinocchio("arm6", &["models/arm6.urdf"]);
}

#[test]
fn mismatched_rows_are_an_error_not_a_panic() {
    let fx = fixture("arm6");
    let cases = fx["cases"].as_array().unwrap();
    let mut tau = rows(cases, "tau");
    tau.pop();
    let input = json!({"q": rows(cases, "q"), "v": rows(cases, "v"), "tau": tau});
    let err = run_dynamics(&["models/arm6.urdf"], &input).unwrap_err();
    assert!(err.starts_with("error:"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

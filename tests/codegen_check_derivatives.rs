//! `gnms check-derivatives` on every shipped model, end to end through the binary and its JSON.
//!
//! Bounds: the generated f and Jacobians are exact-arithmetic transcriptions of the generic code, so they
//! agree with f64 and run-time duals to rounding (1e-12 relative, |a - b| / max(|b|, 1)); central
//! differences with h = 1e-6 max(1, |z|) are good to about 1e-8, so 1e-6 is asserted for them.

use std::process::Command;

fn check(model: &str) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_gnms"))
        .args(["check-derivatives", model, "--samples", "40", "--json", "-"])
        .output()
        .expect("run gnms");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON report")
}

fn err(v: &serde_json::Value, key: &str, which: &str) -> f64 {
    v[key][which]
        .as_f64()
        .unwrap_or_else(|| panic!("{key}.{which} in {v}"))
}

#[test]
fn shipped_models_pass_the_derivative_checks() {
    for model in ["scalar", "cartpole", "cartpole_split"] {
        let v = check(model);
        assert_eq!(v["model"], model);
        assert_eq!(v["samples"], 40);
        assert!(err(&v, "f_vs_f64", "max_rel") <= 1e-14, "{v}");
        assert!(err(&v, "jac_vs_dual", "max_rel") <= 1e-12, "{v}");
        assert!(err(&v, "jac_vs_fd", "max_rel") <= 1e-6, "{v}");
        assert!(err(&v, "step_jac_vs_fd", "max_rel") <= 1e-6, "{v}");
        // Errors are measured, not vacuous: finite differences never agree to the last bit.
        assert!(err(&v, "jac_vs_fd", "max_abs") > 0.0, "{v}");
    }
}

#[test]
fn unknown_model_is_an_error_naming_the_shipped_ones() {
    let out = Command::new(env!("CARGO_BIN_EXE_gnms"))
        .args(["check-derivatives", "nope"])
        .output()
        .expect("run gnms");
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("cartpole"), "{stderr}");
}

//! `gnms check-derivatives` on the shipped robots (HyQ, the 6-DoF arm, the double pendulum), end to
//! end through the binary and its JSON.
//!
//! Bounds (relative |a - b| / max(|b|, 1), as the command reports them):
//! - f and A_c, B_c against the generic f64 code and run-time duals: rounding only. HyQ's `f_jac` is
//!   traced through the inverse-dynamics route (RNEA, mass matrix, LTL solve) while the duals go
//!   through ABA, so they agree to 1e-11 rather than bit for bit. The emitted code fuses
//!   multiply-adds (on FMA CPUs) and multiplies by reciprocals instead of dividing, so even f is
//!   not bit for bit the generic code: 1e-12 (HyQ measured 1.3e-13, its mass matrix's condition of
//!   ~1e4 amplifying the last-bit differences).
//! - against central differences (h = 1e-6 max(1, |z|)): the difference quotient's rounding error is
//!   about cond(M) eps |f| / h. HyQ's light shanks give joint accelerations of 1e4-1e5 rad/s^2 and a
//!   mass matrix conditioned around 1e4, so that error reaches 1e-4 relative there (measured: up to
//!   1.6e-4 for A_c, 8.3e-4 for the 1 ms RK4 step over 200 samples); the bound is 1e-3 for HyQ, 1e-4
//!   for the arm (measured 2e-5) and 1e-6 for the double pendulum (measured 4e-9).

use std::process::Command;

fn check(model: &str, samples: usize) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_gnms"))
        .args(["check-derivatives", model, "--samples"])
        .arg(samples.to_string())
        .args(["--json", "-"])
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

fn assert_bounds(model: &str, samples: usize, dual: f64, fd: f64) {
    let v = check(model, samples);
    assert_eq!(v["model"], model);
    assert_eq!(v["samples"], samples);
    assert!(err(&v, "f_vs_f64", "max_rel") <= 1e-12, "{v}");
    assert!(err(&v, "jac_vs_dual", "max_rel") <= dual, "{v}");
    assert!(err(&v, "jac_vs_fd", "max_rel") <= fd, "{v}");
    assert!(err(&v, "step_jac_vs_fd", "max_rel") <= fd, "{v}");
    // Errors are measured, not vacuous: finite differences never agree to the last bit.
    assert!(err(&v, "jac_vs_fd", "max_abs") > 0.0, "{v}");
    assert!(err(&v, "step_jac_vs_fd", "max_abs") > 0.0, "{v}");
}

#[test]
fn hyq_passes_the_derivative_checks() {
    assert_bounds("hyq", 10, 1e-11, 1e-3);
}

#[test]
fn arm6_passes_the_derivative_checks() {
    assert_bounds("arm6", 20, 1e-12, 1e-4);
}

#[test]
fn double_pendulum_passes_the_derivative_checks() {
    assert_bounds("double_pendulum", 40, 1e-12, 1e-6);
}

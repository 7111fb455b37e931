//! `gnms solve scalar` from the command line: the JSON schema of the issue, and the same answers as the
//! library.

use std::process::Command;

fn solve_json(args: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_gnms"))
        .args(["solve", "scalar", "--json", "-"])
        .args(args)
        .output()
        .expect("run gnms");
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The table goes to stderr when the JSON goes to stdout.
    assert!(String::from_utf8_lossy(&out.stderr).contains("C (eq. 16)"));
    serde_json::from_slice(&out.stdout).expect("stdout is JSON")
}

fn check_run(run: &serde_json::Value, intervals: u64, closed_loop: bool) {
    assert_eq!(run["model"], "scalar");
    assert_eq!(run["algorithm"]["intervals"], intervals);
    assert_eq!(run["algorithm"]["closed_loop"], closed_loop);
    assert_eq!(run["status"], "converged");
    assert_eq!(run["converged"], true);
    let its = run["iterations"].as_array().unwrap();
    assert!(its.len() > 2);
    for (k, it) in its.iter().enumerate() {
        assert_eq!(it["iteration"], k as u64);
        for f in ["cost", "defect_sum", "du_norm", "step", "time_ms"] {
            assert!(it[f].is_f64(), "{f} in iteration {k}");
        }
    }
    let fin = &run["final"];
    assert_eq!(fin["defect_norms"].as_array().unwrap().len(), 300);
    assert_eq!(fin["x"].as_array().unwrap().len(), 301);
    assert_eq!(fin["u"].as_array().unwrap().len(), 300);
    assert_eq!(fin["x"][0][0], 1.5);
    assert!(fin["defect_sum"].as_f64().unwrap() < 1e-10);
}

#[test]
fn one_algorithm_gives_the_issue_schema() {
    let v = solve_json(&["--algorithm", "gnms:5", "--threads", "2"]);
    check_run(&v, 5, false);
    assert_eq!(v["runs"].as_array().unwrap().len(), 1);
}

#[test]
fn several_algorithms_agree_and_the_first_is_the_top_level() {
    let v = solve_json(&["--algorithm", "ilqr,gnms,ilqr-gnms:5", "--full-step"]);
    check_run(&v, 1, true);
    let runs = v["runs"].as_array().unwrap();
    check_run(&runs[1], 300, false);
    check_run(&runs[2], 5, true);
    let costs: Vec<f64> = runs
        .iter()
        .map(|r| r["final"]["cost"].as_f64().unwrap())
        .collect();
    for c in &costs {
        assert!((c - costs[0]).abs() < 1e-8 * costs[0], "{costs:?}");
    }
}

#[test]
fn a_bad_algorithm_name_is_an_error_not_a_panic() {
    let out = Command::new(env!("CARGO_BIN_EXE_gnms"))
        .args(["solve", "scalar", "--algorithm", "gnms:0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown algorithm"));
}

#[test]
fn the_plot_is_an_svg_with_the_four_panels() {
    let path = std::env::temp_dir().join(format!("gnms_solver_cli_{}.svg", std::process::id()));
    let out = Command::new(env!("CARGO_BIN_EXE_gnms"))
        .args(["solve", "scalar", "--max-iterations", "30", "--plot"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let svg = std::fs::read_to_string(&path).unwrap();
    std::fs::remove_file(&path).ok();
    assert!(svg.starts_with("<svg"));
    for title in ["state x", "control u", "defects d_n", "control update", "gnms:5, iteration 1", "initial guess"] {
        assert!(svg.contains(title), "{title}");
    }
}

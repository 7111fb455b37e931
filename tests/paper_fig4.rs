//! Fig. 4 machinery on short horizons: the family converges to one minimum from one dynamically
//! consistent guess, iLQR never leaves defects, and `paper::fig4::run` writes the summary
//! schema, the plot and the animation.

use gnms::generated::hyq::HyqModel;
use gnms::paper::fig4::{self, Fig4Options};
use gnms::paper::trot::{self, TrotConfig};
use gnms::solver::{LineSearch, Settings, Solver, Variant};

/// A short trot problem made non-trivial: the robot starts 3 cm low with its knees bent further, and
/// the guess is the rollout of the stand's PD law held at that pose (dynamically consistent).
#[test]
fn family_reaches_one_minimum_from_a_consistent_guess() {
    let robot = trot::robot().unwrap();
    let cfg = TrotConfig {
        duration: 0.1,
        ..TrotConfig::default()
    };
    let mut t = trot::trot(&robot, HyqModel, cfg).unwrap();
    let mut start = t.stand.clone();
    start.x[5] -= 0.03;
    for leg in 0..4 {
        start.x[trot::Q + 3 * leg + 2] *= 1.1;
    }
    t.problem.x0 = start.x;
    let guess = trot::pd_rollout(&t.problem.dynamics, &start, t.problem.stages).unwrap();
    let mut finals = Vec::new();
    for v in [
        Variant::ilqr(),
        Variant::gnms(),
        Variant::ilqr_gnms(10),
        Variant::gnms_m(10),
    ] {
        let settings = Settings {
            variant: v,
            max_iterations: 30,
            j_rel_min: 1e-9,
            d_max: 1e-8,
            line_search: LineSearch::FullStep,
            ..Settings::default()
        };
        let r = Solver::new(t.problem.clone(), settings)
            .unwrap()
            .solve(&guess)
            .unwrap();
        assert!(r.converged(), "{v}: {:?}", r.status);
        // The guess is dynamically consistent: no variant starts with defects.
        assert!(r.iterations[0].defect_sum < 1e-12, "{v}");
        if v == Variant::ilqr() {
            assert!(r.iterations.iter().all(|i| i.defect_sum == 0.0));
        }
        // Measured: 28.53 -> 14.56 for every variant.
        assert!(r.last().cost < 0.6 * r.iterations[0].cost, "{v}");
        finals.push((v, r.last().cost));
    }
    let j0 = finals[0].1;
    for (v, j) in &finals {
        assert!((j - j0).abs() <= 1e-6 * j0, "{v}: {j} vs iLQR {j0}");
    }
}

#[test]
fn run_writes_summary_plot_and_animation() {
    let dir = std::env::temp_dir().join(format!("gnms-fig4-test-{}", std::process::id()));
    let mut opts = Fig4Options::paper(dir.clone());
    opts.trot.duration = 0.04;
    opts.algorithms = vec![Variant::ilqr(), Variant::gnms()];
    opts.max_iterations = 5;
    opts.fps = 50.0;
    let robot = trot::robot().unwrap();
    let (summary, results) = fig4::run(&robot, HyqModel, &opts).unwrap();
    assert_eq!(results.len(), 2);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(json["experiment"], "fig4");
    let runs = json["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    for (run, name) in runs.iter().zip(["ilqr", "gnms"]) {
        assert_eq!(run["algorithm"], name);
        for key in [
            "status",
            "iterations",
            "final_cost",
            "final_defect_sum",
            "time_s",
        ] {
            assert!(!run[key].is_null(), "{key}");
        }
    }
    assert_eq!(
        runs[0]["final_cost"].as_f64().unwrap(),
        summary.runs[0].final_cost
    );
    // iterations_to_1pct: the first iterate within 1 % of the lowest converged final cost with
    // defects below 1e-2, recomputed here from the iterations.
    let minimum = results
        .iter()
        .filter(|r| r.converged())
        .map(|r| r.last().cost)
        .fold(f64::INFINITY, f64::min);
    for (run, r) in summary.runs.iter().zip(&results) {
        let near = |i: &gnms::solver::IterationRecord| {
            (i.cost - minimum).abs() <= 1e-2 * minimum && i.defect_sum < 1e-2
        };
        let expected = r.iterations.iter().position(near);
        assert_eq!(run.iterations_to_1pct, expected, "{}", run.algorithm);
        if r.converged() {
            assert!(expected.is_some(), "{}", run.algorithm);
        }
    }
    let svg = std::fs::read_to_string(dir.join("fig4.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("control update"));
    let anim = std::fs::read_to_string(dir.join("trot.svg")).unwrap();
    // 40 ms at 50 frames per second: 3 frames per animated polyline (trunk + 4 legs, 2 views).
    assert_eq!(anim.matches("<animate ").count(), 10);
    let csv = std::fs::read_to_string(dir.join("fig4_iterations.csv")).unwrap();
    assert!(csv.starts_with("algorithm,iteration,cost,defect_sum,du_norm"));
    std::fs::remove_dir_all(&dir).ok();
}

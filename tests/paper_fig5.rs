//! Figs. 5/6 machinery on a tiny tracking problem: the unperturbed trot is the tracking problem's
//! solution, perturbed runs contract linearly to it, with exact sensitivities the full-step variants
//! share one asymptotic rate (the issue's first-order argument), and summary.json has the schema.

use gnms::generated::hyq::HyqModel;
use gnms::paper::fig5::{self, TrackingOptions};
use gnms::paper::trot::{self, TrotConfig};
use gnms::solver::{Cost, Sensitivity, Variant};

fn options(dir: std::path::PathBuf) -> TrackingOptions {
    TrackingOptions {
        trot: TrotConfig {
            duration: 0.25,
            ..TrotConfig::default()
        },
        stages: 50,
        samples: 2,
        seed: 7,
        threads: 2,
        out: dir,
    }
}

#[test]
fn perturbed_runs_contract_and_exact_rates_coincide() {
    let robot = trot::robot().unwrap();
    let opts = options(std::env::temp_dir());
    let reference = fig5::optimise_trot(&robot, HyqModel, opts.trot).unwrap();
    let (p, g) = fig5::tracking_problem(
        HyqModel,
        &reference,
        opts.trot,
        opts.stages,
        Sensitivity::Exact,
    )
    .unwrap();
    // The tracked trot is the exact solution: zero cost along the guess.
    let j: f64 = (0..opts.stages)
        .map(|n| p.cost.stage(n, &g.x[n], &g.u[n]))
        .sum::<f64>()
        + p.cost.terminal(&g.x[opts.stages]);
    assert!(j < 1e-20, "{j}");
    let mut q = p.clone();
    q.x0 += fig5::perturbation(opts.seed, 0);
    let mut rates = Vec::new();
    for v in [Variant::ilqr(), Variant::gnms(), Variant::ilqr_gnms(4)] {
        let out = fig5::perturbed_run(&q, &g, v).unwrap();
        let c = out.rate.unwrap_or_else(|| panic!("{v} unstable"));
        assert!(c > 0.0 && c < 1.0, "{v}: {c}");
        assert_eq!(out.distances[0], 1.0);
        assert!(out.distances[fig5::EARLY_ITERATION] < 0.5, "{v}");
        rates.push(c);
    }
    // Measured 0.272, 0.307, 0.297: equal up to the spread of a three-ratio estimate.
    for c in &rates {
        assert!((c - rates[0]).abs() < 0.2 * rates[0], "{rates:?}");
    }
}

#[test]
fn summary_has_the_issue_schema() {
    let dir = std::env::temp_dir().join(format!("gnms-fig5-test-{}", std::process::id()));
    let mut opts = options(dir.clone());
    opts.samples = 1;
    let robot = trot::robot().unwrap();
    fig5::run(&robot, HyqModel, &opts, None).unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(json["experiment"], "fig5");
    for alg in fig5::ALGORITHMS {
        let r = &json["rates"][alg];
        assert!(
            r.is_null() || (r["mean"].is_f64() && r["std"].is_f64()),
            "{alg}: {r}"
        );
    }
    assert!(dir.join("fig5.svg").exists() && dir.join("fig5_euler_approx.svg").exists());
    std::fs::remove_dir_all(&dir).ok();
}

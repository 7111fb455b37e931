//! Figs. 5/6 machinery on small tracking problems (windows of 12 and 5 stages of a 0.23 s trot, the
//! trot optimised once for all tests): the unperturbed trot is the tracking problem's solution,
//! perturbed runs contract linearly to it, with exact sensitivities the full-step variants share one
//! asymptotic rate (the issue's first-order argument), stopping a run at round-off leaves its rate
//! as a run to the iteration limit measures it, the rate and regression estimates are those of a
//! geometric sequence, and summary.json has the issue's schema with all three sensitivity settings.

use std::sync::OnceLock;

use gnms::generated::hyq::HyqModel;
use gnms::paper::fig5::{self, Reference, Stat, TrackingOptions};
use gnms::paper::fig6;
use gnms::paper::trot::{self, TrotConfig};
use gnms::solver::{Cost, DiscreteDynamics, LineSearch, Sensitivity, Settings, Solver, Variant};

/// Long enough for a window of up to 30 stages from the first swing (0.2 s).
fn trot_config() -> TrotConfig {
    TrotConfig {
        duration: 0.23,
        ..TrotConfig::default()
    }
}

/// The trot after 5 iLQR iterations: dynamically consistent (checked below), so the exact solution
/// of its tracking problem, in a second where the tight tolerance of the experiments takes up to
/// 100 iterations on these short horizons (tens of seconds in the dev profile).
fn reference() -> &'static Reference {
    static REFERENCE: OnceLock<Reference> = OnceLock::new();
    REFERENCE.get_or_init(|| {
        fig5::optimise_trot_for(&trot::robot().unwrap(), HyqModel, trot_config(), 5).unwrap()
    })
}

/// The window of the Fig. 5 tests (GNMS(3) and iLQR-GNMS(3): intervals of 4 stages).
const W: usize = 12;

fn options(dir: std::path::PathBuf, stages: usize) -> TrackingOptions {
    TrackingOptions {
        trot: trot_config(),
        stages,
        intervals: 3,
        samples: 1,
        seed: 7,
        threads: 2,
        out: dir,
    }
}

fn perturbed_problem(
    stages: usize,
    sensitivity: Sensitivity,
) -> (
    trot::TrotProblem<HyqModel>,
    gnms::solver::InitialGuess<36, 12>,
) {
    let (mut p, g) =
        fig5::tracking_problem(HyqModel, reference(), trot_config(), stages, sensitivity).unwrap();
    p.x0 += fig5::perturbation(7, 0);
    (p, g)
}

#[test]
fn perturbed_runs_contract_and_exact_rates_coincide() {
    let (p, g) =
        fig5::tracking_problem(HyqModel, reference(), trot_config(), W, Sensitivity::Exact)
            .unwrap();
    // The tracked trot is the exact solution: zero cost along the guess.
    let j: f64 = (0..W)
        .map(|n| p.cost.stage(n, &g.x[n], &g.u[n]))
        .sum::<f64>()
        + p.cost.terminal(&g.x[W]);
    assert!(j < 1e-20, "{j}");
    // ... and dynamically consistent: its states are the rollout of its controls.
    for n in 0..W {
        let next = p.dynamics.step(n, &g.x[n], &g.u[n]);
        assert!((next - g.x[n + 1]).amax() < 1e-9, "stage {n}");
    }
    let (q, g) = perturbed_problem(W, Sensitivity::Exact);
    let mut rates = Vec::new();
    for v in [Variant::ilqr(), Variant::gnms(), Variant::ilqr_gnms(3)] {
        let out = fig5::perturbed_run(&q, &g, v).unwrap();
        let c = out.rate.unwrap_or_else(|| panic!("{v} unstable"));
        assert!(c > 0.0 && c < 1.0, "{v}: {c}");
        assert_eq!(out.distances[0], 1.0);
        assert_eq!(out.distances[out.iterations], 0.0, "U* is the last iterate");
        assert!(out.distances[fig5::EARLY_ITERATION] < 0.5, "{v}");
        rates.push(c);
    }
    // Equal up to the spread of a three-ratio estimate.
    for c in &rates {
        assert!((c - rates[0]).abs() < 0.2 * rates[0], "{rates:?}");
    }
}

#[test]
fn stopping_at_roundoff_keeps_the_rate_of_a_run_to_the_iteration_limit() {
    let (q, g) = perturbed_problem(W, Sensitivity::Exact);
    let out = fig5::perturbed_run(&q, &g, Variant::ilqr()).unwrap();
    assert!(out.iterations < fig5::MAX_ITERATIONS, "{}", out.iterations);
    // The same iteration with zero tolerances to the limit, its rate by the solver's own estimate.
    let settings = Settings {
        variant: Variant::ilqr(),
        max_iterations: fig5::MAX_ITERATIONS,
        j_rel_min: 0.0,
        d_max: 0.0,
        line_search: LineSearch::FullStep,
        store_iterates: true,
        ..Settings::default()
    };
    let full = Solver::new(q, settings).unwrap().solve(&g).unwrap();
    assert_eq!(full.iterations.len(), fig5::MAX_ITERATIONS + 1);
    let c_full = full.contraction_rate_to(&full.u).unwrap();
    let c = out.rate.unwrap();
    assert!((c - c_full).abs() < 1e-3 * c_full, "{c} vs {c_full}");
    let dist = |u: &[nalgebra::SVector<f64, 12>]| {
        u.iter()
            .zip(&full.u)
            .map(|(a, b)| (a - b).norm_squared())
            .sum::<f64>()
            .sqrt()
    };
    let e0 = dist(&full.iterates[0].u);
    for k in 1..=fig5::EARLY_ITERATION {
        let e = dist(&full.iterates[k].u) / e0;
        assert!(
            (out.distances[k] - e).abs() < 1e-6 * e,
            "e_{k}: {} vs {e}",
            out.distances[k]
        );
    }
}

#[test]
fn rate_and_regression_of_a_geometric_sequence() {
    // e_k = 2 * 0.3^k: every ratio is 0.3, ln e_k = ln 2 + k ln 0.3.
    let e: Vec<f64> = (0..30).map(|k| 2.0 * 0.3f64.powi(k)).collect();
    assert!((fig5::contraction_rate(&e, 0.0).unwrap() - 0.3).abs() < 1e-12);
    let stats: Vec<Stat> = e
        .iter()
        .map(|&mean| Stat {
            mean,
            std: 0.1 * mean,
        })
        .collect();
    let r = fig5::regression(&stats).unwrap();
    assert!(
        (r.rate - 0.3).abs() < 1e-12 && (r.intercept - 2f64.ln()).abs() < 1e-10,
        "{r:?}"
    );
    assert_eq!(r.from, fig5::REGRESSION_FROM);
    // The last k with e_k > 1e-9 e_1 = 6e-10: 0.3^k > 3e-10 for k <= 18.
    assert_eq!(r.to, 18);
    // A floor hides the tail: ratios 0.5 above it, noise below.
    let mut e: Vec<f64> = (0..12).map(|k| 0.5f64.powi(k)).collect();
    e.extend([1e-3, 1e-2, 1e-4]);
    assert!((fig5::contraction_rate(&e, 2e-3).unwrap() - 0.5).abs() < 1e-12);
    assert_eq!(fig5::contraction_rate(&e[..2], 0.0), None);
}

#[test]
fn fig5_summary_has_the_issue_schema_and_every_setting() {
    let dir = std::env::temp_dir().join(format!("gnms-fig5-test-{}", std::process::id()));
    let opts = options(dir.clone(), W);
    let robot = trot::robot().unwrap();
    fig5::run(&robot, HyqModel, &opts, Some(reference())).unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(json["experiment"], "fig5");
    for v in fig5::algorithms(opts.intervals) {
        let alg = v.to_string();
        for rates in [
            &json["rates"],
            &json["euler_approx"]["rates"],
            &json["backward_euler"]["rates"],
        ] {
            let r = &rates[&alg];
            assert!(
                r.is_null() || (r["mean"].is_f64() && r["std"].is_f64()),
                "{alg}: {r}"
            );
        }
        // Exact sensitivities: every algorithm stable on this sample.
        assert!(json["rates"][&alg]["mean"].is_f64(), "{alg}");
        assert_eq!(json["unstable_samples"][&alg], 0, "{alg}");
    }
    let csv = std::fs::read_to_string(dir.join("fig5_distances.csv")).unwrap();
    for (_, tag) in fig5::SETTINGS {
        assert!(
            csv.lines().any(|l| l.starts_with(&format!("{tag},"))),
            "{tag}"
        );
    }
    for f in [
        "fig5.svg",
        "fig5_euler_approx.svg",
        "fig5_backward_euler.svg",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn fig6_summary_has_the_issue_schema_and_gnms_n_is_ilqr_gnms_n() {
    let dir = std::env::temp_dir().join(format!("gnms-fig6-test-{}", std::process::id()));
    let opts = options(dir.clone(), 5);
    let robot = trot::robot().unwrap();
    fig6::run(&robot, HyqModel, &opts, Some(reference())).unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(json["experiment"], "fig6");
    let rows = json["rates"].as_array().unwrap();
    let ms: Vec<u64> = rows.iter().map(|r| r["M"].as_u64().unwrap()).collect();
    assert_eq!(ms, [1, 2, 5]);
    for r in rows {
        for key in ["gnms_m", "ilqr_gnms_m"] {
            assert!(r[key].is_null() || r[key].is_f64(), "{r}");
            for setting in ["exact", "euler_approx", "backward_euler"] {
                let s = &r[setting][key];
                assert!(s.is_null() || s["mean"].is_f64(), "{setting}: {r}");
            }
        }
    }
    // M = N: one-stage intervals, where the closed-loop rollout u + du_ff + L dx is the open-loop
    // u + du, so both variants are one iteration.
    let last = &rows[2];
    let (a, b) = (
        last["gnms_m"].as_f64().unwrap(),
        last["ilqr_gnms_m"].as_f64().unwrap(),
    );
    assert!((a - b).abs() < 1e-6 * a, "{a} vs {b}");
    assert!(dir.join("fig6.svg").exists());
    std::fs::remove_dir_all(&dir).ok();
}

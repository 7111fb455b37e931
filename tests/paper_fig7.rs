//! fig7 pieces at test size: the receding trot cost moves with the horizon, the tiled reference
//! repeats its gait period, the plant's mass mismatch acts through the contacts only, short
//! closed-loop runs with the paper's full steps trot without falling, and `run` writes the summary.json
//! of issue 5.

use gnms::paper::fig7::{self, Fig7Config, Fig7Task, RecedingTrot};
use gnms::paper::plant::{Clock, PlantModel, TaskCost};
use gnms::paper::trot;
use gnms::solver::{ContinuousModel, Cost, RecedingCost, Variant};
use nalgebra::SVector;

fn stand() -> trot::Stand {
    let robot = trot::robot().unwrap();
    trot::settle(&robot, &gnms::generated::hyq::HyqModel, 1e-3, 1).unwrap()
}

#[test]
fn receding_trot_cost_moves_with_the_horizon() {
    let stand = stand();
    let n = 30;
    let mut c = RecedingTrot::new(stand.clone(), 0.004, n);
    let mut x = stand.x;
    x[7] += 0.1;
    x[30] -= 0.5;
    let u = stand.u.add_scalar(3.0);
    let before: Vec<f64> = (0..n).map(|k| c.stage(k, &x, &u)).collect();
    c.advance(7);
    for k in 0..n - 7 {
        assert_eq!(c.stage(k, &x, &u), before[k + 7], "stage {k}");
    }
    // The bookkeeping cost at absolute stage j is the horizon's stage j - start.
    for k in 0..n {
        assert_eq!(c.running(7 + k as u64, &x, &u), c.stage(k, &x, &u));
    }
    // The reference trots: some leg's hip moves away from the stand within the first gait period.
    let moved = (0..150u64)
        .map(|j| {
            let r = c.joint_reference(j);
            (0..12)
                .map(|i| (r[i] - stand.x[6 + i]).abs())
                .fold(0.0, f64::max)
        })
        .fold(0.0, f64::max);
    assert!(moved > 0.2, "largest joint excursion {moved}");
}

#[test]
fn trunk_mass_mismatch_changes_contact_dynamics_not_free_fall() {
    assert!(PlantModel::with_trunk_mass_scale(0.0).is_err());
    assert!(PlantModel::with_trunk_mass_scale(f64::NAN).is_err());
    let nominal = PlantModel::with_trunk_mass_scale(1.0).unwrap();
    let heavy = PlantModel::with_trunk_mass_scale(1.3).unwrap();
    let stand = stand();
    let (a, b) = (nominal.f(&stand.x, &stand.u), heavy.f(&stand.x, &stand.u));
    // Standing: the same spring forces carry more mass, so the trunk accelerates differently.
    assert!((a[23] - b[23]).abs() > 0.1, "{} vs {}", a[23], b[23]);
    // Lifted 1 m, at rest, no torques: both fall with g (up to the legs' swing under gravity, which
    // couples into the trunk's acceleration).
    let mut x = stand.x;
    x[5] += 1.0;
    x.fixed_rows_mut::<18>(18).fill(0.0);
    let u = SVector::zeros();
    for m in [&nominal, &heavy] {
        let f = m.f(&x, &u);
        assert!((f[23] + 9.81).abs() < 0.05, "free fall {}", f[23]);
    }
}

/// Test size: a 20-stage horizon, a reference of 1.2 s (the stand and the tiled second gait period)
/// from 4 iLQR iterations, 0.3 s simulated on a fixed clock.
fn small(algorithms: Vec<Variant>) -> Fig7Config {
    Fig7Config {
        duration: 0.3,
        stages: 20,
        threads: 2,
        algorithms,
        warmup_iterations: 10,
        reference_iterations: 4,
        reference_duration: 1.2,
        progress: false,
        // Charged computation times independent of the machine's load: a reproducible run.
        clock: Clock::Fixed {
            feedback_ms: 1.0,
            preparation_ms: 6.0,
        },
        ..Fig7Config::default()
    }
}

#[test]
fn the_reference_is_a_rollout_tiled_with_its_gait_period() {
    let config = small(vec![]);
    let stand = stand();
    let r = fig7::optimise_reference(&config, &stand).unwrap();
    // 4 ms stages: the period is 0.5 s and starts at 0.7 s.
    assert_eq!((r.period, r.periodic_from), (125, 175));
    assert_eq!(r.x.len(), 301);
    assert_eq!(r.x[0], stand.x);
    for j in [0u64, 174, 175, 299] {
        assert_eq!(r.state(j), &r.x[j as usize], "{j}");
    }
    for j in [300u64, 301, 1000, 175 + 125 * 40 + 17] {
        let k = 175 + (j - 175) % 125;
        assert_eq!(r.state(j), &r.x[k as usize], "{j}");
        assert_eq!(r.control(j), &r.u[k as usize], "{j}");
    }
    // The seam is the jump from the end of the period back to its start.
    assert_eq!(r.seam, (r.x[300] - r.x[175]).amax());
    let too_short = Fig7Config {
        reference_duration: 1.0,
        ..config
    };
    assert!(fig7::optimise_reference(&too_short, &stand).is_err());
}

#[test]
fn a_short_full_step_run_tracks_the_trot_without_falling() {
    let config = small(vec![
        Variant::ilqr(),
        Variant::gnms(),
        Variant::gnms_m(5),
        Variant::ilqr_gnms(5),
    ]);
    // Through the first swing of the (LF, RH) pair, [0.2, 0.4] s.
    let config = Fig7Config {
        duration: 0.44,
        ..config
    };
    assert_eq!(config.step, 1.0, "the paper's full step");
    assert_eq!(config.task, Fig7Task::Tracking);
    let setup = fig7::setup(&config).unwrap();
    let reference = setup.reference.clone().unwrap();
    let plant = PlantModel::with_trunk_mass_scale(1.0).unwrap();
    // How far the reference's joints move from the stand in the simulated window: it trots.
    let excursion = (0..110u64)
        .flat_map(|j| {
            let q = reference.state(j).fixed_rows::<12>(6).into_owned();
            (0..12).map(move |i| (q[i] - setup.stand.x[6 + i]).abs())
        })
        .fold(0.0, f64::max);
    assert!(excursion > 0.05, "reference excursion {excursion}");
    for &v in &config.algorithms {
        let r = fig7::run_one(&config, v, &setup, &plant, None).unwrap();
        assert!(!r.fell, "{v}: {:?}", r.stopped);
        assert_eq!(r.stopped, None, "{v}");
        assert!(r.cycles >= 3, "{v}: {} cycles", r.cycles);
        assert_eq!(r.cycle_ms.len(), r.cycles);
        assert!((r.simulated_s - 0.44).abs() < 1e-9);
        // One trace row per 4 ms grid time.
        assert_eq!(r.trace.len(), 110);
        assert!(r.accumulated_cost.is_finite() && r.accumulated_cost > 0.0);
        // The joints follow the reference closely compared with how far it moves.
        let worst = r
            .trace
            .iter()
            .zip(&r.trace_ref)
            .map(|(row, rf)| {
                (0..12)
                    .map(|i| (row[4 + i] - rf[i]).abs())
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max);
        assert!(
            worst < 0.2 * excursion,
            "{v}: joint error {worst} vs excursion {excursion}"
        );
        // The fixed clock makes the run independent of the machine's load: a second run is identical.
        if v == Variant::gnms() {
            let again = fig7::run_one(&config, v, &setup, &plant, None).unwrap();
            assert_eq!(again.accumulated_cost, r.accumulated_cost, "{v}");
            assert_eq!(again.trace, r.trace, "{v}");
        }
        // The trunk stays near its standing height.
        for row in &r.trace {
            assert!(
                (row[1] - setup.stand.x[5]).abs() < 0.1,
                "{v}: z = {}",
                row[1]
            );
        }
    }
}

#[test]
fn run_writes_the_summary_of_issue_5() {
    let dir = std::env::temp_dir().join(format!("gnms-fig7-{}", std::process::id()));
    let mut config = small(vec![Variant::ilqr(), Variant::gnms_m(5)]);
    config.duration = 0.1;
    let summary = fig7::run(&config, &dir).unwrap();
    let text = std::fs::read_to_string(dir.join("summary.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["experiment"], "fig7");
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    for r in runs {
        let keys: Vec<&str> = r.as_object().unwrap().keys().map(|k| k.as_str()).collect();
        let mut keys = keys;
        keys.sort();
        assert_eq!(
            keys,
            [
                "algorithm",
                "cycle_ms",
                "fell",
                "mpc_hz",
                "relative_cost",
                "threads"
            ]
        );
        assert!(r["cycle_ms"]["median"].as_f64().unwrap() > 0.0);
        assert!(
            r["cycle_ms"]["p99"].as_f64().unwrap() >= r["cycle_ms"]["median"].as_f64().unwrap()
        );
    }
    assert_eq!(runs[0]["algorithm"], "ilqr");
    assert_eq!(runs[0]["relative_cost"], 1.0);
    assert_eq!(summary.runs[1].algorithm, "gnms:5");
    for f in [
        "fig7.svg",
        "fig7_trajectories.svg",
        "fig7_runs.csv",
        "fig7_trajectories.csv",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_non_positive_trunk_mass_scale_is_an_error_before_any_work() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_gnms"))
        .args(["paper", "fig7", "--trunk-mass-scale", "0", "--out"])
        .arg(std::env::temp_dir().join(format!("gnms-fig7-mass-{}", std::process::id())))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("trunk_mass_scale"), "{err}");
}

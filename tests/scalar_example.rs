//! The paper's 1-D example (Sec. IV-A): x' = (1 + x) x + u, x(0) = 1.5, dt = 0.01, N = 300, one RK4 step
//! per control interval, J = sum 1/2 R u^2 dt + 1/2 Q_N x_N^2.

use gnms::handwritten::scalar::{self, Scalar};
use gnms::solver::{ContinuousModel, Settings, SolveResult, Solver, Status, Variant};
use nalgebra::{SMatrix, SVector};

fn tight(variant: Variant) -> Settings {
    Settings {
        variant,
        max_iterations: 60,
        j_rel_min: 1e-13,
        d_max: 1e-12,
        store_iterates: true,
        ..Settings::default()
    }
}

fn solve(settings: Settings) -> SolveResult<1, 1> {
    Solver::new(scalar::problem().unwrap(), settings)
        .unwrap()
        .solve(&scalar::initial_guess())
        .unwrap()
}

const PAPER_VARIANTS: [Variant; 4] = [
    Variant::ilqr(),
    Variant::gnms(),
    Variant::gnms_m(5),
    Variant::ilqr_gnms(5),
];

/// The single-shooting objective, written independently of the solver and its integrator: an RK4 step of
/// x' = (1 + x) x + u per control interval.
fn single_shooting_cost(u: &[f64]) -> f64 {
    let f = |x: f64, u: f64| (1.0 + x) * x + u;
    let h = scalar::DT;
    let mut x = scalar::X0;
    let mut j = 0.0;
    for &un in u {
        let k1 = f(x, un);
        let k2 = f(x + 0.5 * h * k1, un);
        let k3 = f(x + 0.5 * h * k2, un);
        let k4 = f(x + h * k3, un);
        x += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
        j += 0.5 * scalar::R * un * un * h;
    }
    j + 0.5 * scalar::Q_FINAL * x * x
}

/// Gradient of the single-shooting objective by central differences.
fn fd_gradient(u: &[f64]) -> Vec<f64> {
    let eps = 1e-6;
    let mut v = u.to_vec();
    (0..u.len())
        .map(|n| {
            v[n] = u[n] + eps;
            let up = single_shooting_cost(&v);
            v[n] = u[n] - eps;
            let down = single_shooting_cost(&v);
            v[n] = u[n];
            (up - down) / (2.0 * eps)
        })
        .collect()
}

#[test]
fn hand_written_jacobians_match_central_differences() {
    for (x, u) in [(1.5, 0.0), (-0.3, 2.0), (4.0, -1.0)] {
        let mut a = SMatrix::zeros();
        let mut b = SMatrix::zeros();
        let f = Scalar.f_jac(&SVector::from([x]), &SVector::from([u]), &mut a, &mut b);
        assert_eq!(f[0], (1.0 + x) * x + u);
        let e = 1e-6;
        let fx = |x: f64, u: f64| Scalar.f(&SVector::from([x]), &SVector::from([u]))[0];
        assert!((a[0] - (fx(x + e, u) - fx(x - e, u)) / (2.0 * e)).abs() < 1e-8);
        assert!((b[0] - (fx(x, u + e) - fx(x, u - e)) / (2.0 * e)).abs() < 1e-8);
    }
}

#[test]
fn the_four_variants_reach_the_same_true_optimum() {
    let results: Vec<_> = PAPER_VARIANTS.iter().map(|&v| solve(tight(v))).collect();
    let j_ref = results[0].last().cost;
    for (v, r) in PAPER_VARIANTS.iter().zip(&results) {
        assert_eq!(r.status, Status::Converged, "{v}");
        let j = r.last().cost;
        assert!(
            ((j - j_ref) / j_ref).abs() < 1e-8,
            "{v}: cost {j} vs iLQR {j_ref}"
        );
        assert!(
            r.last().defect_sum < 1e-12,
            "{v}: defects {}",
            r.last().defect_sum
        );
        // Independent optimality check: the solution's controls make the gradient of the single-shooting
        // objective (own RK4, central differences) vanish, and that objective equals the reported cost.
        let u: Vec<f64> = r.u.iter().map(|u| u[0]).collect();
        assert!(
            ((single_shooting_cost(&u) - j) / j).abs() < 1e-10,
            "{v}: cost of the controls"
        );
        // At the optimum the terminal term of the gradient cancels the control term R dt u_n.
        let control_term = u
            .iter()
            .fold(0.0f64, |m, u| m.max((scalar::R * scalar::DT * u).abs()));
        let g_max = fd_gradient(&u).iter().fold(0.0f64, |m, g| m.max(g.abs()));
        // Stopped on the relative cost change, which is quadratic in the control error, so the controls are
        // only accurate to about 1e-6 here; the next test iterates to round-off.
        assert!(
            g_max < 1e-5 * control_term,
            "{v}: gradient {g_max:e}, control term {control_term:e}"
        );
    }
}

#[test]
fn iterated_to_round_off_the_gradient_of_the_single_shooting_objective_vanishes() {
    for v in [Variant::ilqr(), Variant::gnms()] {
        let r = solve(Settings {
            max_iterations: 70,
            j_rel_min: 0.0,
            d_max: 0.0,
            ..tight(v)
        });
        let u: Vec<f64> = r.u.iter().map(|u| u[0]).collect();
        let control_term = u
            .iter()
            .fold(0.0f64, |m, u| m.max((scalar::R * scalar::DT * u).abs()));
        let g_max = fd_gradient(&u).iter().fold(0.0f64, |m, g| m.max(g.abs()));
        assert!(
            // Central differences with eps = 1e-6 resolve the gradient to about 1e-11 here.
            g_max < 1e-7 * control_term,
            "{v}: gradient {g_max:e}, control term {control_term:e}"
        );
    }
}

#[test]
fn ilqr_has_zero_defects_at_every_iteration() {
    let r = solve(tight(Variant::ilqr()));
    assert!(r.iterates.len() > 2);
    for (k, it) in r.iterates.iter().enumerate() {
        assert!(it.defects.iter().all(|d| d[0] == 0.0), "iterate {k}");
        assert_eq!(r.iterations[k].defect_sum, 0.0);
    }
}

#[test]
fn gnms5_defects_sit_only_at_the_interval_ends_every_0_6_s() {
    let r = solve(Settings {
        max_iterations: 1,
        ..tight(Variant::gnms_m(5))
    });
    let it1 = &r.iterates[1];
    // d_n joins x_{n+1}: the interval ends are t = 0.6, 1.2, 1.8, 2.4 s.
    let ends: Vec<usize> = it1
        .defects
        .iter()
        .enumerate()
        .filter(|(_, d)| d[0] != 0.0)
        .map(|(n, _)| n)
        .collect();
    let times: Vec<f64> = ends.iter().map(|&n| (n + 1) as f64 * scalar::DT).collect();
    assert_eq!(ends, [59, 119, 179, 239], "times {times:?}");
    // The guess was inconsistent there too (iteration 0), and the defects are not negligible.
    assert!(r.iterations[0].defect_sum > 0.1);
    assert!(it1.defects[59][0].abs() > 1e-6);
}

#[test]
fn contraction_rates_are_reported_for_every_variant() {
    for v in PAPER_VARIANTS {
        let r = solve(tight(v));
        let c = r
            .contraction_rate()
            .unwrap_or_else(|| panic!("{v}: no rate"));
        assert!(c > 0.0 && c < 1.0, "{v}: {c}");
    }
}

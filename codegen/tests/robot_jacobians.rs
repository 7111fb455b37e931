//! The robot models go through the code generator's Jacobian path: f, A_c and B_c of the traced graph
//! (the robot's own inverse-dynamics route, `eval_jacobians`, with contacts) equal run-time `Dual64`
//! derivatives pushed through its `eval` (ABA) away from the trace point, to 1e-12 relative.

use gnms_codegen::derive::{trace_f_jac, trace_f_jac_deferred, Layout};
use gnms_codegen::rbd::Robot;
use gnms_codegen::{DeferredSolve, GenericModel, Seeding};
use num_dual::Dual64;
use std::path::PathBuf;

#[test]
fn traced_robot_jacobians_equal_run_time_duals() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models");
    for file in ["arm6.toml", "hyq.toml"] {
        let robot = Robot::from_toml_file(dir.join(file)).unwrap();
        let (nx, nu) = (robot.nx(), robot.nu());
        let layout = Layout { nx, nu };
        let g = trace_f_jac(&robot, &robot.trace_point(), Seeding::Chunks8).unwrap();
        assert_eq!(g.frozen_comparisons(), 0, "{file}");
        let z: Vec<f64> = (0..nx + nu)
            .map(|i| 0.3 * ((i * 5 + 1) as f64 * 0.61).sin())
            .collect();
        let traced = g.eval(&z).unwrap();
        let mut f = vec![0.0; nx];
        robot.eval(&z[..nx], &z[nx..], &mut f);
        for i in 0..nx {
            assert!(
                (traced[i] - f[i]).abs() <= 1e-12 * f[i].abs().max(1.0),
                "{file} f_{i}"
            );
        }
        for j in 0..nx + nu {
            let d: Vec<Dual64> = z
                .iter()
                .enumerate()
                .map(|(k, &v)| Dual64::new(v, if k == j { 1.0 } else { 0.0 }))
                .collect();
            let mut out = vec![Dual64::from_re(0.0); nx];
            robot.eval(&d[..nx], &d[nx..], &mut out);
            for i in 0..nx {
                let t = traced[layout.nx + j * nx + i];
                let want = out[i].eps;
                assert!(
                    (t - want).abs() <= 1e-12 * want.abs().max(1.0),
                    "{file}: d f_{i} / d z_{j}: traced {t}, run time {want}"
                );
            }
        }
    }
}

/// The deferred route ([`GenericModel::eval_jacobian_rhs`], what the Builder emits with a solve
/// kernel) traced, then finished by the solve its [`DeferredSolve`] documents, written out here:
/// f, A_c and B_c equal run-time `Dual64` derivatives through `eval` (ABA), to 1e-12 relative.
#[test]
fn deferred_route_with_its_documented_solve_equals_run_time_duals() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models");
    for file in ["arm6.toml", "hyq.toml"] {
        let robot = Robot::from_toml_file(dir.join(file)).unwrap();
        let (nx, nu) = (robot.nx(), robot.nu());
        let (g, spec) = trace_f_jac_deferred(&robot, &robot.trace_point())
            .unwrap()
            .expect("robots defer their mass-matrix solves");
        let (n, row) = (spec.n, spec.row);
        assert_eq!(g.outputs().len(), nx * (1 + nx + nu) + spec.factor_len());
        let z: Vec<f64> = (0..nx + nu)
            .map(|i| 0.3 * ((i * 5 + 1) as f64 * 0.61).sin())
            .collect();
        let out = g.eval(&z).unwrap();
        let fac = &out[nx * (1 + nx + nu)..];
        let u = |i: usize, j: usize| fac[DeferredSolve::u_index(i, j)];
        for j in 0..nx + nu {
            let mut col: Vec<f64> = out[nx + j * nx..nx + (j + 1) * nx].to_vec();
            let r = &mut col[row..row + n];
            for i in (0..n).rev() {
                for k in (i + 1)..n {
                    r[i] -= u(k, i) * r[k];
                }
            }
            for (i, ri) in r.iter_mut().enumerate() {
                *ri *= fac[n * (n - 1) / 2 + i];
            }
            for i in 0..n {
                for k in 0..i {
                    r[i] -= u(i, k) * r[k];
                }
            }
            let d: Vec<Dual64> = z
                .iter()
                .enumerate()
                .map(|(k, &v)| Dual64::new(v, if k == j { 1.0 } else { 0.0 }))
                .collect();
            let mut want = vec![Dual64::from_re(0.0); nx];
            robot.eval(&d[..nx], &d[nx..], &mut want);
            for i in 0..nx {
                if j == 0 {
                    let f = want[i].re;
                    assert!(
                        (out[i] - f).abs() <= 1e-12 * f.abs().max(1.0),
                        "{file} f_{i}"
                    );
                }
                let w = want[i].eps;
                assert!(
                    (col[i] - w).abs() <= 1e-12 * w.abs().max(1.0),
                    "{file}: d f_{i} / d z_{j}: deferred {}, run time {w}",
                    col[i]
                );
            }
        }
    }
}

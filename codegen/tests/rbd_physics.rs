//! Physics checks of the rigid-body algorithms that need no reference implementation: identities
//! between RNEA, CRBA and ABA, symmetry and definiteness of M, kinematics against finite
//! differences, energy conservation, and derivatives through dual numbers.

use gnms_codegen::rbd::{
    aba, aba_with_forces, cholesky_in_place, crba, euler_xyz_rates, forward_kinematics, rnea,
    rnea_with_forces, rotation_from_euler_xyz, Data, Force, Model, Robot, Root,
};
use gnms_codegen::GenericModel;
use num_dual::Dual64;
use std::path::PathBuf;

fn models_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models")
}

/// Small deterministic generator (tests must not depend on a random crate's stream).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
    fn vec(&mut self, n: usize, scale: f64) -> Vec<f64> {
        (0..n).map(|_| self.next() * scale).collect()
    }
}

fn random_q(model: &Model, rng: &mut Lcg) -> Vec<f64> {
    let mut q = rng.vec(model.nq(), 1.0);
    if model.is_floating() {
        let n = (q[3..7].iter().map(|x| x * x).sum::<f64>()).sqrt();
        for x in &mut q[3..7] {
            *x /= n;
        }
    }
    q
}

fn models() -> Vec<(&'static str, Model)> {
    let d = models_dir();
    vec![
        (
            "hyq floating",
            Model::from_urdf_file(d.join("hyq.urdf"), Root::Floating).unwrap(),
        ),
        (
            "hyq fixed",
            Model::from_urdf_file(d.join("hyq.urdf"), Root::Fixed).unwrap(),
        ),
        (
            "arm6",
            Model::from_urdf_file(d.join("arm6.urdf"), Root::Fixed).unwrap(),
        ),
        (
            "cartpole",
            Model::from_urdf_file(d.join("cartpole.urdf"), Root::Fixed).unwrap(),
        ),
        (
            "double pendulum floating",
            Model::from_urdf_file(d.join("double_pendulum.urdf"), Root::Floating).unwrap(),
        ),
    ]
}

fn max_rel_err(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(1.0f64, |m, x| m.max(x.abs()));
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs() / scale))
}

#[test]
fn rnea_of_aba_gives_back_tau() {
    let mut rng = Lcg(1);
    for (name, model) in models() {
        let mut data = Data::<f64>::new(&model);
        for _ in 0..5 {
            let q = random_q(&model, &mut rng);
            let v = rng.vec(model.nv(), 2.0);
            let tau = rng.vec(model.nv(), 20.0);
            let ddq = aba(&model, &mut data, &q, &v, &tau).unwrap().to_vec();
            let back = rnea(&model, &mut data, &q, &v, &ddq).unwrap().to_vec();
            let e = max_rel_err(&back, &tau);
            assert!(
                e < 1e-10,
                "{name}: RNEA(ABA(tau)) differs from tau by {e:e}"
            );

            // With external forces on every body as well.
            let fext: Vec<Force<f64>> = (0..model.bodies.len())
                .map(|_| Force {
                    ang: [rng.next(), rng.next(), rng.next()],
                    lin: [rng.next() * 10.0, rng.next() * 10.0, rng.next() * 10.0],
                })
                .collect();
            let ddq = aba_with_forces(&model, &mut data, &q, &v, &tau, &fext)
                .unwrap()
                .to_vec();
            let back = rnea_with_forces(&model, &mut data, &q, &v, &ddq, &fext)
                .unwrap()
                .to_vec();
            let e = max_rel_err(&back, &tau);
            assert!(
                e < 1e-10,
                "{name}: with forces, RNEA(ABA(tau)) differs by {e:e}"
            );
        }
    }
}

#[test]
fn mass_matrix_is_symmetric_positive_definite_and_matches_rnea_columns() {
    let mut rng = Lcg(2);
    for (name, model) in models() {
        let nv = model.nv();
        let mut data = Data::<f64>::new(&model);
        for _ in 0..3 {
            let q = random_q(&model, &mut rng);
            let m = crba(&model, &mut data, &q).unwrap().to_vec();
            for i in 0..nv {
                for j in 0..nv {
                    assert!(
                        (m[i * nv + j] - m[j * nv + i]).abs() < 1e-12,
                        "{name}: M not symmetric at ({i}, {j})"
                    );
                }
            }
            let mut l = m.clone();
            cholesky_in_place(nv, &mut l).unwrap();
            for i in 0..nv {
                assert!(
                    l[i * nv + i] > 0.0,
                    "{name}: M not positive definite (pivot {i})"
                );
            }
            // Column k of M is RNEA(q, 0, e_k) - RNEA(q, 0, 0): gravity cancels, no velocity terms.
            let zero = vec![0.0; nv];
            let g = rnea(&model, &mut data, &q, &zero, &zero).unwrap().to_vec();
            for k in 0..nv {
                let mut e = zero.clone();
                e[k] = 1.0;
                let t = rnea(&model, &mut data, &q, &zero, &e).unwrap().to_vec();
                let col: Vec<f64> = (0..nv).map(|i| t[i] - g[i]).collect();
                let mcol: Vec<f64> = (0..nv).map(|i| m[i * nv + k]).collect();
                let err = max_rel_err(&col, &mcol);
                assert!(
                    err < 1e-10,
                    "{name}: CRBA column {k} vs RNEA differs by {err:e}"
                );
            }
        }
    }
}

#[test]
fn hyq_mass_and_feet_match_the_reference_figures() {
    // Figures of hyq-model.md, read with Pinocchio from the third-party URDF.
    let model = Model::from_urdf_file(models_dir().join("hyq.urdf"), Root::Floating).unwrap();
    assert_eq!((model.nq(), model.nv()), (19, 18));
    assert!(
        (model.total_mass() - 86.774).abs() < 1e-3,
        "mass {}",
        model.total_mass()
    );
    let names = model.joint_names();
    let legs = ["lf", "lh", "rf", "rh"];
    let expected: Vec<String> = legs
        .iter()
        .flat_map(|l| ["haa", "hfe", "kfe"].map(|j| format!("{l}_{j}_joint")))
        .collect();
    assert_eq!(names, expected);
    let mut data = Data::<f64>::new(&model);
    let mut q = vec![0.0; 19];
    q[6] = 1.0;
    forward_kinematics(&model, &mut data, &q, &[0.0; 18]).unwrap();
    for leg in legs {
        let p = data.frame_position(&model, model.frame_id(&format!("{leg}_foot")).unwrap());
        let sx = if leg.ends_with('f') { 1.0 } else { -1.0 };
        let sy = if leg.starts_with('l') { 1.0 } else { -1.0 };
        let want = [sx * 0.3735, sy * 0.207, -0.776];
        for k in 0..3 {
            assert!(
                (p[k] - want[k]).abs() < 1e-4,
                "{leg}_foot at {p:?}, expected {want:?}"
            );
        }
    }
}

/// Frame velocities from FK against central differences of frame positions along the motion. The
/// floating base moves through the Euler-angle state of `Robot`, which also checks the Euler rates.
#[test]
fn frame_velocities_match_finite_differences_of_positions() {
    let robot = Robot::from_toml_file(models_dir().join("hyq.toml")).unwrap();
    let model = &robot.model;
    let mut rng = Lcg(3);
    let nx = robot.nx();
    let npos = nx / 2;
    let mut x = rng.vec(nx, 0.5);
    x[5] += 0.6;
    let u = vec![0.0; robot.nu()];
    let mut xdot = vec![0.0; nx];
    robot.eval(&x, &u, &mut xdot);
    let mut data = Data::<f64>::new(model);
    let feet = ["lf_foot", "rh_foot", "rf_hfe_joint", "trunk"];
    let pos_at = |xs: &[f64], data: &mut Data<f64>| -> Vec<[f64; 3]> {
        let (q, v) = robot.state_to_pinocchio(xs).unwrap();
        forward_kinematics(model, data, &q, &v).unwrap();
        feet.iter()
            .map(|f| data.frame_position(model, model.frame_id(f).unwrap()))
            .collect()
    };
    let h = 1e-6;
    let step = |s: f64| -> Vec<f64> {
        let mut y = x.clone();
        for i in 0..npos {
            y[i] += s * xdot[i];
        }
        y
    };
    let plus = pos_at(&step(h), &mut data);
    let minus = pos_at(&step(-h), &mut data);
    let (q, v) = robot.state_to_pinocchio(&x).unwrap();
    forward_kinematics(model, &mut data, &q, &v).unwrap();
    for (k, f) in feet.iter().enumerate() {
        let vel = data.frame_linear_velocity(model, model.frame_id(f).unwrap());
        for c in 0..3 {
            let fd = (plus[k][c] - minus[k][c]) / (2.0 * h);
            assert!(
                (fd - vel[c]).abs() < 1e-6 * (1.0 + vel[c].abs()),
                "{f}: velocity[{c}] = {} but finite differences give {fd}",
                vel[c]
            );
        }
    }
}

#[test]
fn euler_rates_reproduce_the_body_angular_velocity() {
    // R(θ)^T dR/dt = [ω]x with dθ/dt = rates(θ, ω).
    let theta = [0.3, -0.4, 0.7];
    let omega = [0.5, -1.2, 0.8];
    let rates = euler_xyz_rates(theta[0], theta[1], theta[2], &omega);
    let h = 1e-6;
    let rot = |s: f64| {
        rotation_from_euler_xyz(
            theta[0] + s * rates[0],
            theta[1] + s * rates[1],
            theta[2] + s * rates[2],
        )
    };
    let (rp, rm, r) = (rot(h), rot(-h), rot(0.0));
    let mut w = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            for k in 0..3 {
                w[i][j] += r[k][i] * (rp[k][j] - rm[k][j]) / (2.0 * h);
            }
        }
    }
    let got = [w[2][1], w[0][2], w[1][0]];
    for k in 0..3 {
        assert!(
            (got[k] - omega[k]).abs() < 1e-8,
            "omega {got:?} vs {omega:?}"
        );
    }
    // And R = Rx Ry Rz: the third column is Rx(a) Ry(b) e_z = (sb, -sa cb, ca cb).
    let (sa, ca, sb, cb) = (
        theta[0].sin(),
        theta[0].cos(),
        theta[1].sin(),
        theta[1].cos(),
    );
    let col = [r[0][2], r[1][2], r[2][2]];
    let want = [sb, -sa * cb, ca * cb];
    for k in 0..3 {
        assert!((col[k] - want[k]).abs() < 1e-14);
    }
}

fn energy(model: &Model, data: &mut Data<f64>, q: &[f64], v: &[f64]) -> f64 {
    let nv = model.nv();
    let m = crba(model, data, q).unwrap().to_vec();
    let mut kin = 0.0;
    for i in 0..nv {
        for j in 0..nv {
            kin += 0.5 * v[i] * m[i * nv + j] * v[j];
        }
    }
    // Potential energy -sum m_i g . c_i, with c_i the world centre of mass of body i.
    let mut pot = 0.0;
    for (i, b) in model.bodies.iter().enumerate() {
        let x = &data.o_m_i[i];
        let h = b.inertia.h;
        for k in 0..3 {
            let world_h = x.rot[k][0] * h[0]
                + x.rot[k][1] * h[1]
                + x.rot[k][2] * h[2]
                + b.inertia.mass * x.pos[k];
            pot -= model.gravity[k] * world_h;
        }
    }
    kin + pot
}

/// Without contact, torque or damping the total energy is conserved; RK4 with a fine step keeps
/// the drift far below the energy exchanged between kinetic and potential.
#[test]
fn energy_is_conserved_without_contact_torque_or_damping() {
    for (name, file, root, dt, steps) in [
        ("hyq floating", "hyq.urdf", Root::Floating, 2e-4, 1000),
        ("arm6", "arm6.urdf", Root::Fixed, 2e-4, 1000),
        (
            "double pendulum",
            "double_pendulum.urdf",
            Root::Fixed,
            2e-4,
            1000,
        ),
    ] {
        let model = Model::from_urdf_file(models_dir().join(file), root).unwrap();
        let robot = Robot::new("m".into(), model.clone(), None, None, None).unwrap();
        let mut ws = robot.workspace::<f64>();
        let nx = robot.nx();
        let mut rng = Lcg(4);
        let mut x = rng.vec(nx, 0.8);
        let u = vec![0.0; robot.nu()];
        let mut data = Data::<f64>::new(&model);
        let e_of = |x: &[f64], data: &mut Data<f64>| {
            let (q, v) = robot.state_to_pinocchio(x).unwrap();
            energy(&model, data, &q, &v)
        };
        let e0 = e_of(&x, &mut data);
        let (mut k1, mut k2, mut k3, mut k4) =
            (vec![0.0; nx], vec![0.0; nx], vec![0.0; nx], vec![0.0; nx]);
        let mut y = vec![0.0; nx];
        let mut swing: f64 = 0.0;
        for _ in 0..steps {
            robot.eval_with(&mut ws, &x, &u, &mut k1).unwrap();
            for i in 0..nx {
                y[i] = x[i] + 0.5 * dt * k1[i];
            }
            robot.eval_with(&mut ws, &y, &u, &mut k2).unwrap();
            for i in 0..nx {
                y[i] = x[i] + 0.5 * dt * k2[i];
            }
            robot.eval_with(&mut ws, &y, &u, &mut k3).unwrap();
            for i in 0..nx {
                y[i] = x[i] + dt * k3[i];
            }
            robot.eval_with(&mut ws, &y, &u, &mut k4).unwrap();
            for i in 0..nx {
                x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            let (q, v) = robot.state_to_pinocchio(&x).unwrap();
            let nv = model.nv();
            let kin = {
                let m = crba(&model, &mut data, &q).unwrap();
                (0..nv * nv)
                    .map(|ij| 0.5 * v[ij / nv] * m[ij] * v[ij % nv])
                    .sum::<f64>()
            };
            swing = swing.max(kin);
        }
        let e1 = e_of(&x, &mut data);
        let drift = (e1 - e0).abs();
        assert!(swing > 0.1, "{name}: the test does not move ({swing})");
        assert!(
            drift < 1e-7 * (1.0 + e0.abs()),
            "{name}: energy drifted from {e0} to {e1} over {} s",
            dt * steps as f64
        );
    }
}

/// f evaluated on dual numbers gives the directional derivative that central differences give:
/// the dynamics, contact included, are differentiable through the generic scalar.
#[test]
fn dual_numbers_differentiate_the_robot_dynamics() {
    let robot = Robot::from_toml_file(models_dir().join("hyq.toml")).unwrap();
    let nx = robot.nx();
    let nu = robot.nu();
    let mut rng = Lcg(5);
    let mut x = rng.vec(nx, 0.3);
    x[5] = 0.55; // feet near the ground: contact forces matter
    let u = rng.vec(nu, 10.0);
    let dir_x = rng.vec(nx, 1.0);
    let dir_u = rng.vec(nu, 1.0);
    let xd: Vec<Dual64> = x
        .iter()
        .zip(&dir_x)
        .map(|(&a, &d)| Dual64::new(a, d))
        .collect();
    let ud: Vec<Dual64> = u
        .iter()
        .zip(&dir_u)
        .map(|(&a, &d)| Dual64::new(a, d))
        .collect();
    let mut fd = vec![Dual64::from(0.0); nx];
    robot.eval(&xd, &ud, &mut fd);
    let h = 1e-6;
    let shifted = |s: f64| {
        let xs: Vec<f64> = x.iter().zip(&dir_x).map(|(a, d)| a + s * d).collect();
        let us: Vec<f64> = u.iter().zip(&dir_u).map(|(a, d)| a + s * d).collect();
        let mut out = vec![0.0; nx];
        robot.eval(&xs, &us, &mut out);
        out
    };
    let (p, m) = (shifted(h), shifted(-h));
    let mut f0 = vec![0.0; nx];
    robot.eval(&x, &u, &mut f0);
    for i in 0..nx {
        assert!((fd[i].re - f0[i]).abs() < 1e-12 * (1.0 + f0[i].abs()));
        let central = (p[i] - m[i]) / (2.0 * h);
        let dual = fd[i].eps;
        assert!(
            (central - dual).abs() < 1e-5 * (1.0 + dual.abs()),
            "component {i}: dual {dual} vs central differences {central}"
        );
    }
}

#[test]
fn dimension_mismatches_are_errors_not_panics() {
    let model = Model::from_urdf_file(models_dir().join("arm6.urdf"), Root::Fixed).unwrap();
    let mut data = Data::<f64>::new(&model);
    let n = model.nv();
    assert!(rnea(
        &model,
        &mut data,
        &vec![0.0; n + 1],
        &vec![0.0; n],
        &vec![0.0; n]
    )
    .is_err());
    assert!(aba(
        &model,
        &mut data,
        &vec![0.0; n],
        &vec![0.0; n],
        &vec![0.0; n - 1]
    )
    .is_err());
    assert!(crba(&model, &mut data, &[]).is_err());
    let other = Model::from_urdf_file(models_dir().join("hyq.urdf"), Root::Floating).unwrap();
    let mut wrong = Data::<f64>::new(&other);
    assert!(crba(&model, &mut wrong, &vec![0.0; n]).is_err());
}

/// The state-layout inverse dynamics and mass matrix that RNEA-based derivatives build on:
/// `ID(x, f_v(x, u)) = B u` and `ID(x, a) - ID(x, 0) = M a`, contact included.
#[test]
fn state_inverse_dynamics_inverts_f_and_is_affine_in_the_mass_matrix() {
    for file in ["hyq.toml", "arm6.toml", "cartpole.toml"] {
        let robot = Robot::from_toml_file(models_dir().join(file)).unwrap();
        let (nx, nu) = (robot.nx(), robot.nu());
        let nv = nx / 2;
        let mut ws = robot.workspace::<f64>();
        let mut rng = Lcg(6);
        let mut x = rng.vec(nx, 0.5);
        if robot.model.is_floating() {
            x[5] = 0.55;
        }
        let u = rng.vec(nu, 10.0);
        let mut xdot = vec![0.0; nx];
        robot.eval_with(&mut ws, &x, &u, &mut xdot).unwrap();
        let acc = xdot[nv..].to_vec();
        let mut id = vec![0.0; nv];
        robot
            .inverse_dynamics_with(&mut ws, &x, &acc, &mut id)
            .unwrap();
        let mut bu = vec![0.0; nv];
        for k in 0..nu {
            bu[robot.control_index_in_state(k)] += u[k];
        }
        let mut m = vec![0.0; nv * nv];
        robot.mass_matrix_with(&mut ws, &x, &mut m).unwrap();
        let mut id0 = vec![0.0; nv];
        robot
            .inverse_dynamics_with(&mut ws, &x, &vec![0.0; nv], &mut id0)
            .unwrap();
        // Relative to the largest generalized force at play (deep feet push with kN).
        let scale = id0.iter().chain(&bu).fold(1.0f64, |a, x| a.max(x.abs()));
        let e = id
            .iter()
            .zip(&bu)
            .fold(0.0f64, |a, (p, q)| a.max((p - q).abs()))
            / scale;
        assert!(
            e < 1e-10,
            "{file}: ID(x, f_v(x, u)) differs from B u by {e:e} of {scale}"
        );
        let a = rng.vec(nv, 1.0);
        let mut ida = vec![0.0; nv];
        robot
            .inverse_dynamics_with(&mut ws, &x, &a, &mut ida)
            .unwrap();
        let lhs: Vec<f64> = (0..nv).map(|i| ida[i] - id0[i]).collect();
        let ma: Vec<f64> = (0..nv)
            .map(|i| (0..nv).map(|j| m[i * nv + j] * a[j]).sum())
            .collect();
        let e = lhs
            .iter()
            .zip(&ma)
            .fold(0.0f64, |a, (p, q)| a.max((p - q).abs()))
            / scale;
        assert!(
            e < 1e-10,
            "{file}: ID(x, a) - ID(x, 0) differs from M a by {e:e} of {scale}"
        );
        for i in 0..nv {
            for j in 0..nv {
                assert!((m[i * nv + j] - m[j * nv + i]).abs() < 1e-12);
            }
        }
    }
}

/// Both factorisations solve `M x = b`; ABA's accelerations equal `M^{-1} (tau - h)`.
#[test]
fn ltl_and_cholesky_solve_the_mass_matrix_like_aba() {
    use gnms_codegen::rbd::{cholesky_solve_in_place, ltl_in_place, ltl_solve_in_place};
    let mut rng = Lcg(7);
    for (name, model) in models() {
        let nv = model.nv();
        let mut data = Data::<f64>::new(&model);
        let q = random_q(&model, &mut rng);
        let v = rng.vec(nv, 1.0);
        let tau = rng.vec(nv, 10.0);
        let ddq = aba(&model, &mut data, &q, &v, &tau).unwrap().to_vec();
        let h = rnea(&model, &mut data, &q, &v, &vec![0.0; nv])
            .unwrap()
            .to_vec();
        let m = crba(&model, &mut data, &q).unwrap().to_vec();
        let rhs: Vec<f64> = (0..nv).map(|i| tau[i] - h[i]).collect();
        let (mut l1, mut l2) = (m.clone(), m.clone());
        ltl_in_place(nv, &mut l1).unwrap();
        cholesky_in_place(nv, &mut l2).unwrap();
        let (mut x1, mut x2) = (rhs.clone(), rhs.clone());
        ltl_solve_in_place(nv, &l1, &mut x1).unwrap();
        cholesky_solve_in_place(nv, &l2, &mut x2).unwrap();
        for (label, x) in [("LTL", &x1), ("Cholesky", &x2)] {
            let e = max_rel_err(x, &ddq);
            assert!(e < 1e-9, "{name}: {label} solve differs from ABA by {e:e}");
        }
    }
}

/// f, A_c and B_c by the inverse-dynamics route equal f and the dual-number Jacobians pushed
/// through ABA (which the test above checks against finite differences).
#[test]
fn rnea_route_jacobians_equal_duals_through_aba() {
    for file in ["hyq.toml", "arm6.toml", "cartpole.toml"] {
        let robot = Robot::from_toml_file(models_dir().join(file)).unwrap();
        let (nx, nu) = (robot.nx(), robot.nu());
        let mut rng = Lcg(8);
        let mut x = rng.vec(nx, 0.4);
        if robot.model.is_floating() {
            x[5] = 0.57;
        }
        let u = rng.vec(nu, 10.0);
        let mut jw = robot.jacobian_workspace::<f64>();
        let (mut f, mut a, mut b) = (vec![0.0; nx], vec![0.0; nx * nx], vec![0.0; nx * nu]);
        robot
            .eval_jacobians_with(&mut jw, &x, &u, &mut f, &mut a, &mut b)
            .unwrap();
        let mut f0 = vec![0.0; nx];
        robot.eval(&x, &u, &mut f0);
        let scale = f0.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        for i in 0..nx {
            assert!(
                (f[i] - f0[i]).abs() < 1e-10 * scale,
                "{file}: f[{i}] {} vs {}",
                f[i],
                f0[i]
            );
        }
        for j in 0..nx + nu {
            let xd: Vec<Dual64> = (0..nx)
                .map(|i| Dual64::new(x[i], if i == j { 1.0 } else { 0.0 }))
                .collect();
            let ud: Vec<Dual64> = (0..nu)
                .map(|k| Dual64::new(u[k], if nx + k == j { 1.0 } else { 0.0 }))
                .collect();
            let mut out = vec![Dual64::from(0.0); nx];
            robot.eval(&xd, &ud, &mut out);
            let col = if j < nx {
                &a[j * nx..(j + 1) * nx]
            } else {
                &b[(j - nx) * nx..(j - nx + 1) * nx]
            };
            let cscale = out.iter().fold(1.0f64, |m, v| m.max(v.eps.abs()));
            for i in 0..nx {
                assert!(
                    (col[i] - out[i].eps).abs() < 1e-8 * cscale,
                    "{file}: d f[{i}] / d input {j}: {} vs duals through ABA {}",
                    col[i],
                    out[i].eps
                );
            }
        }
    }
}

/// With the damper off, the exponential contact spring is conservative with potential
/// `k / alpha_n exp(-alpha_n (z - z_offset))` per foot: HyQ dropped on the ground keeps its total
/// energy, which checks that the contact forces act at the feet with the right sign and lever.
#[test]
fn energy_is_conserved_with_an_undamped_contact_spring() {
    use gnms_codegen::rbd::{ContactParams, RobotConfig, Smoothing};
    let d = models_dir();
    let cfg =
        RobotConfig::from_toml_str(&std::fs::read_to_string(d.join("hyq.toml")).unwrap()).unwrap();
    let model = Model::from_urdf_file(d.join("hyq.urdf"), Root::Floating).unwrap();
    let params = ContactParams {
        frames: ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]
            .map(String::from)
            .to_vec(),
        k: 5000.0,
        d: 0.0,
        alpha: 100.0,
        alpha_n: 100.0,
        z_offset: -0.02,
        smoothing: Smoothing::Sigmoid,
    };
    let robot = Robot::new(
        "hyq".into(),
        model.clone(),
        Some(params.clone()),
        cfg.robot.state_joint_order.as_deref(),
        None,
    )
    .unwrap();
    let nx = robot.nx();
    let mut x = vec![0.0; nx];
    let legs = [
        [-0.2, 0.75, -1.5],
        [-0.2, 0.75, -1.5],
        [-0.2, -0.75, 1.5],
        [-0.2, -0.75, 1.5],
    ];
    for (l, j) in legs.iter().enumerate() {
        x[6 + 3 * l..9 + 3 * l].copy_from_slice(j);
    }
    x[0] = 0.05;
    x[5] = 0.58;
    x[23] = -1.0; // falling
    let mut data = Data::<f64>::new(&model);
    let feet: Vec<usize> = params
        .frames
        .iter()
        .map(|f| model.frame_id(f).unwrap())
        .collect();
    let total = |x: &[f64], data: &mut Data<f64>| {
        let (q, v) = robot.state_to_pinocchio(x).unwrap();
        let e = energy(&model, data, &q, &v);
        forward_kinematics(&model, data, &q, &v).unwrap();
        let spring: f64 = feet
            .iter()
            .map(|&f| {
                let z = data.frame_position(&model, f)[2];
                params.k / params.alpha_n * (-params.alpha_n * (z - params.z_offset)).exp()
            })
            .sum();
        (e + spring, spring)
    };
    let (e0, _) = total(&x, &mut data);
    let mut ws = robot.workspace::<f64>();
    let u = vec![0.0; robot.nu()];
    let dt = 5e-5;
    let (mut k1, mut k2, mut k3, mut k4, mut y) = (
        vec![0.0; nx],
        vec![0.0; nx],
        vec![0.0; nx],
        vec![0.0; nx],
        vec![0.0; nx],
    );
    let mut max_spring: f64 = 0.0;
    for step in 0..3000 {
        robot.eval_with(&mut ws, &x, &u, &mut k1).unwrap();
        for i in 0..nx {
            y[i] = x[i] + 0.5 * dt * k1[i];
        }
        robot.eval_with(&mut ws, &y, &u, &mut k2).unwrap();
        for i in 0..nx {
            y[i] = x[i] + 0.5 * dt * k2[i];
        }
        robot.eval_with(&mut ws, &y, &u, &mut k3).unwrap();
        for i in 0..nx {
            y[i] = x[i] + dt * k3[i];
        }
        robot.eval_with(&mut ws, &y, &u, &mut k4).unwrap();
        for i in 0..nx {
            x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        if step % 10 == 0 {
            max_spring = max_spring.max(total(&x, &mut data).1);
        }
    }
    let (e1, _) = total(&x, &mut data);
    println!("energy {e0} -> {e1}, largest spring energy {max_spring} J");
    assert!(
        max_spring > 20.0,
        "the feet never pressed into the ground ({max_spring} J)"
    );
    assert!(
        (e1 - e0).abs() < 1e-6 * e0.abs().max(max_spring),
        "energy drifted from {e0} to {e1}"
    );
}

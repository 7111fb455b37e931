//! The robot dynamics traced by the code generator: the graph must evaluate to the f64 dynamics at
//! points other than the trace point (nothing frozen by a comparison on a traced value), and its
//! size is printed (`cargo test -p gnms-codegen --test rbd_trace -- --nocapture`).

use gnms_codegen::derive::trace_f;
use gnms_codegen::rbd::{Model, Robot, RobotConfig};
use gnms_codegen::GenericModel;
use std::path::PathBuf;

fn models_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models")
}

#[test]
fn traced_robot_dynamics_equal_f64_dynamics_away_from_the_trace_point() {
    for file in ["hyq.toml", "arm6.toml", "cartpole.toml"] {
        let robot = Robot::from_toml_file(models_dir().join(file)).unwrap();
        let (nx, nu) = (robot.nx(), robot.nu());
        let point = robot.trace_point();
        let graph = trace_f(&robot, &point).unwrap();
        assert_eq!(
            graph.frozen_comparisons(),
            0,
            "{file}: a comparison on the state was traced"
        );
        println!(
            "{file}: f has {} operations after folding",
            graph.op_count()
        );
        for seed in 0..3 {
            let z: Vec<f64> = (0..nx + nu)
                .map(|i| 0.4 * ((i * 7 + seed * 13) as f64 * 0.37).sin())
                .collect();
            let mut want = vec![0.0; nx];
            robot.eval(&z[..nx], &z[nx..], &mut want);
            let got = graph.eval(&z).unwrap();
            for i in 0..nx {
                assert!(
                    (got[i] - want[i]).abs() < 1e-9 * (1.0 + want[i].abs()),
                    "{file}: output {i}: graph {} vs f64 {}",
                    got[i],
                    want[i]
                );
            }
        }
    }
}

/// Rounding the quarter-turn rotations of HyQ's joint placements (cos(1.57079632679) = 5e-12)
/// shrinks the traced f and moves the dynamics by far less than the 1e-9 agreement with Pinocchio.
#[test]
fn snapped_rotations_shrink_the_graph_and_keep_the_dynamics() {
    let d = models_dir();
    let text = std::fs::read_to_string(d.join("hyq.toml")).unwrap();
    let cfg = RobotConfig::from_toml_str(&text).unwrap();
    let exact = Model::from_urdf_file(d.join("hyq.urdf"), cfg.robot.root).unwrap();
    let snapped = exact.clone().with_snapped_rotations(1e-9);
    let (a, b) = (
        Robot::from_config(exact, &cfg).unwrap(),
        Robot::from_config(snapped, &cfg).unwrap(),
    );
    let ga = trace_f(&a, &a.trace_point()).unwrap();
    let gb = trace_f(&b, &b.trace_point()).unwrap();
    println!(
        "hyq f: {} operations, {} with snapped rotations",
        ga.op_count(),
        gb.op_count()
    );
    assert!(gb.op_count() < ga.op_count());
    let (nx, nu) = (a.nx(), a.nu());
    let x: Vec<f64> = (0..nx).map(|i| 0.3 * (i as f64 * 0.61).sin()).collect();
    let u: Vec<f64> = (0..nu).map(|i| 5.0 * (i as f64 * 0.3).cos()).collect();
    let (mut fa, mut fb) = (vec![0.0; nx], vec![0.0; nx]);
    a.eval(&x, &u, &mut fa);
    b.eval(&x, &u, &mut fb);
    let scale = fa.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    for i in 0..nx {
        assert!(
            (fa[i] - fb[i]).abs() < 1e-10 * scale,
            "{i}: {} vs {}",
            fa[i],
            fb[i]
        );
    }
    let with_key = format!(
        "{}\n",
        text.replace("[robot]", "[robot]\nsnap_rotations = 1e-9")
    );
    assert_eq!(
        RobotConfig::from_toml_str(&with_key)
            .unwrap()
            .robot
            .snap_rotations,
        Some(1e-9)
    );
}

/// Traced, the LTL factorisation of HyQ's mass matrix keeps its branch sparsity (no fill-in
/// between legs), so it records fewer operations than a Cholesky factorisation in the same order.
#[test]
fn ltl_factorisation_keeps_the_branch_sparsity_when_traced() {
    use gnms_codegen::rbd::{cholesky_in_place, crba, ltl_in_place, Data, Root};
    use gnms_codegen::trace::{trace, Tracer};
    let m = Model::from_urdf_file(models_dir().join("hyq.urdf"), Root::Floating).unwrap();
    let nv = m.nv();
    let mut q: Vec<f64> = (0..m.nq()).map(|i| 0.1 + 0.02 * i as f64).collect();
    q[6] = 1.0;
    let count = |ltl: bool| {
        trace(&q, true, |inp| {
            let mut data = Data::<Tracer>::new(&m);
            let mut mm = crba(&m, &mut data, inp).unwrap().to_vec();
            if ltl {
                ltl_in_place(nv, &mut mm).unwrap();
            } else {
                cholesky_in_place(nv, &mut mm).unwrap();
            }
            (0..nv)
                .flat_map(|i| (0..=i).map(move |j| (i, j)))
                .map(|(i, j)| mm[i * nv + j])
                .collect()
        })
        .unwrap()
        .op_count()
    };
    let (ltl, chol) = (count(true), count(false));
    println!("HyQ CRBA + factorisation: LTL {ltl} operations, Cholesky {chol}");
    assert!(ltl < chol);
}

/// The inverse-dynamics route traced whole: same values as on f64 away from the trace point, and
/// its size next to duals pushed through ABA (printed with --nocapture).
#[test]
fn rnea_route_traces_and_is_smaller_than_duals_through_aba() {
    use gnms_codegen::derive::{trace_f_jac, Seeding};
    use gnms_codegen::trace::{trace, Tracer};
    let d = models_dir();
    let text = std::fs::read_to_string(d.join("hyq.toml")).unwrap();
    let cfg = RobotConfig::from_toml_str(&text).unwrap();
    let m = Model::from_urdf_file(d.join("hyq.urdf"), cfg.robot.root)
        .unwrap()
        .with_snapped_rotations(1e-9);
    let robot = Robot::from_config(m, &cfg).unwrap();
    let (nx, nu) = (robot.nx(), robot.nu());
    let point = robot.trace_point();
    let graph = trace(&point, true, |inp| {
        let mut jw = robot.jacobian_workspace::<Tracer>();
        let z = Tracer::constant(0.0);
        let (mut f, mut a, mut b) = (vec![z; nx], vec![z; nx * nx], vec![z; nx * nu]);
        robot
            .eval_jacobians_with(&mut jw, &inp[..nx], &inp[nx..], &mut f, &mut a, &mut b)
            .unwrap();
        // The generator takes f from the same route (so f_jac's f is bit for bit f).
        f.into_iter().chain(a).chain(b).collect()
    })
    .unwrap();
    assert_eq!(graph.frozen_comparisons(), 0);
    // The generator takes the robot's own route...
    let generated = trace_f_jac(&robot, &point, Seeding::Chunks16).unwrap();
    assert_eq!(generated.op_count(), graph.op_count());
    // ...and would otherwise push duals through ABA (`eval`).
    struct ThroughAba<'a>(&'a Robot);
    impl GenericModel for ThroughAba<'_> {
        fn name(&self) -> &str {
            self.0.name()
        }
        fn nx(&self) -> usize {
            self.0.nx()
        }
        fn nu(&self) -> usize {
            self.0.nu()
        }
        fn eval<T: gnms_codegen::Scalar>(&self, x: &[T], u: &[T], xdot: &mut [T]) {
            self.0.eval(x, u, xdot)
        }
    }
    let aba_route = trace_f_jac(&ThroughAba(&robot), &point, Seeding::Chunks16).unwrap();
    println!(
        "HyQ f + A_c + B_c: {} operations by the RNEA route, {} by duals through ABA",
        graph.op_count(),
        aba_route.op_count()
    );
    assert!(graph.op_count() < aba_route.op_count());
    let z: Vec<f64> = (0..nx + nu)
        .map(|i| 0.3 * (i as f64 * 0.41).cos())
        .collect();
    let mut jw = robot.jacobian_workspace::<f64>();
    let (mut f, mut a, mut b) = (vec![0.0; nx], vec![0.0; nx * nx], vec![0.0; nx * nu]);
    robot
        .eval_jacobians_with(&mut jw, &z[..nx], &z[nx..], &mut f, &mut a, &mut b)
        .unwrap();
    let want: Vec<f64> = f.into_iter().chain(a).chain(b).collect();
    let got = graph.eval(&z).unwrap();
    let scale = want.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    for i in 0..want.len() {
        assert!(
            (got[i] - want[i]).abs() < 1e-9 * scale,
            "output {i}: {} vs {}",
            got[i],
            want[i]
        );
    }
}

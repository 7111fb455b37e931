//! The robot dynamics traced by the code generator: the graph must evaluate to the f64 dynamics at
//! points other than the trace point (nothing frozen by a comparison on a traced value), and its
//! size is printed (`cargo test -p gnms-codegen --test rbd_trace -- --nocapture`).

use gnms_codegen::derive::trace_f;
use gnms_codegen::rbd::Robot;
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

//! The Builder: typed errors for bad models and bad output directories, deterministic output, and
//! emission details (infinite constants, splitting).

use gnms_codegen::models::{CartPole, ScalarSystem, Synthetic};
use gnms_codegen::{BuildError, Builder, GenericModel, Integrator, Scalar};

/// x' = c: no output depends on a state or a control.
struct Constant;
impl GenericModel for Constant {
    fn name(&self) -> &str {
        "constant"
    }
    fn nx(&self) -> usize {
        1
    }
    fn nu(&self) -> usize {
        1
    }
    fn eval<T: Scalar>(&self, _x: &[T], _u: &[T], xdot: &mut [T]) {
        xdot[0] = T::from(3.0);
    }
}

/// x' = x * NaN (a URDF parameter that failed to parse, say).
struct NanParameter;
impl GenericModel for NanParameter {
    fn name(&self) -> &str {
        "nan_parameter"
    }
    fn nx(&self) -> usize {
        1
    }
    fn nu(&self) -> usize {
        1
    }
    fn eval<T: Scalar>(&self, x: &[T], u: &[T], xdot: &mut [T]) {
        xdot[0] = x[0] * f64::NAN + u[0];
    }
}

/// Claims two states but its trace point has the wrong length.
struct BadPoint;
impl GenericModel for BadPoint {
    fn name(&self) -> &str {
        "bad_point"
    }
    fn nx(&self) -> usize {
        2
    }
    fn nu(&self) -> usize {
        1
    }
    fn eval<T: Scalar>(&self, x: &[T], u: &[T], xdot: &mut [T]) {
        xdot[0] = x[1] + u[0];
        xdot[1] = x[0];
    }
    fn trace_point(&self) -> Vec<f64> {
        vec![0.0; 2]
    }
}

/// Claims one state but reads a second one: its eval indexes out of bounds.
struct ReadsTooMuch;
impl GenericModel for ReadsTooMuch {
    fn name(&self) -> &str {
        "reads_too_much"
    }
    fn nx(&self) -> usize {
        1
    }
    fn nu(&self) -> usize {
        1
    }
    fn eval<T: Scalar>(&self, x: &[T], u: &[T], xdot: &mut [T]) {
        xdot[0] = x[0] + x[1] + u[0];
    }
}

/// x' = x + u + inf: an infinite constant (an unlimited URDF joint, say) survives into the code.
struct Infinite;
impl GenericModel for Infinite {
    fn name(&self) -> &str {
        "infinite"
    }
    fn nx(&self) -> usize {
        1
    }
    fn nu(&self) -> usize {
        1
    }
    fn eval<T: Scalar>(&self, x: &[T], u: &[T], xdot: &mut [T]) {
        xdot[0] = (x[0] + u[0]).atan() - (x[0] * f64::NEG_INFINITY).atan() * 0.5;
    }
}

#[test]
fn constant_dynamics_are_rejected() {
    let e = Builder::new().model(Constant).render().unwrap_err();
    assert!(
        matches!(e, BuildError::Independent { ref model } if model == "constant"),
        "{e}"
    );
}

#[test]
fn nan_constants_are_rejected() {
    let e = Builder::new().model(NanParameter).render().unwrap_err();
    assert!(
        matches!(e, BuildError::NanConstant { ref model } if model == "nan_parameter"),
        "{e}"
    );
}

#[test]
fn mismatched_dimensions_are_rejected() {
    let e = Builder::new().model(BadPoint).render().unwrap_err();
    assert!(
        matches!(e, BuildError::Dimensions { ref model, .. } if model == "bad_point"),
        "{e}"
    );
    let e = Builder::new().model(ReadsTooMuch).render().unwrap_err();
    assert!(
        matches!(e, BuildError::Panicked { ref model, .. } if model == "reads_too_much"),
        "{e}"
    );
    let none = Synthetic {
        nx: 0,
        nu: 1,
        layers: 1,
    };
    let e = Builder::new().model(none).render().unwrap_err();
    assert!(matches!(e, BuildError::Dimensions { .. }), "{e}");
}

#[test]
fn bad_options_and_names_are_rejected() {
    assert!(matches!(Builder::new().render(), Err(BuildError::NoModels)));
    let e = Builder::new()
        .model(ScalarSystem)
        .substeps(0)
        .render()
        .unwrap_err();
    assert!(matches!(e, BuildError::Option(_)));
    let e = Builder::new()
        .model(ScalarSystem)
        .split(0)
        .render()
        .unwrap_err();
    assert!(matches!(e, BuildError::Option(_)));
    let e = Builder::new()
        .model(ScalarSystem)
        .model(ScalarSystem)
        .render()
        .unwrap_err();
    assert!(matches!(e, BuildError::DuplicateName { .. }));
}

#[test]
fn unwritable_output_directory_is_an_error() {
    let dir = std::env::temp_dir().join(format!("gnms-builder-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("a-file");
    std::fs::write(&file, b"not a directory").unwrap();
    let e = Builder::new()
        .model(ScalarSystem)
        .out_dir(file.join("sub"))
        .generate()
        .unwrap_err();
    assert!(matches!(e, BuildError::OutDir { .. }), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn generation_is_deterministic_and_writes_files() {
    let dir = std::env::temp_dir().join(format!("gnms-builder-det-{}", std::process::id()));
    let build = || {
        Builder::new()
            .model(ScalarSystem)
            .model(CartPole::default())
            .out_dir(&dir)
    };
    let first = build().render().unwrap();
    let second = build().render().unwrap();
    for (a, b) in first.iter().zip(&second) {
        assert_eq!(a.contents, b.contents);
    }
    let reports = build().generate().unwrap();
    assert_eq!(reports.len(), 2);
    let on_disk = std::fs::read_to_string(dir.join("cartpole.rs")).unwrap();
    assert_eq!(on_disk, first[1].contents);
    // Regenerating over existing files gives the same bytes.
    build().generate().unwrap();
    assert_eq!(
        std::fs::read_to_string(dir.join("cartpole.rs")).unwrap(),
        on_disk
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn report_counts_match_the_cartpole_structure() {
    let g = Builder::new().model(CartPole::default()).render().unwrap();
    let r = &g[0].report;
    assert_eq!((r.nx, r.nu, r.inputs, r.outputs), (4, 1, 5, 24));
    // A_c: rows p', theta' are the identity on the rates (2 entries); rows p'', theta'' depend on
    // theta and theta' only (4 entries). B_c: p'' and theta''.
    assert_eq!((r.nnz_a, r.nnz_b), (6, 2));
    assert!(r.ops_f_jac < r.ops_recorded, "{r:?}");
    assert!(r.ops_f < r.ops_f_jac);
    assert_eq!(r.frozen_comparisons, 0);
    assert_eq!(r.lines, g[0].contents.lines().count());
}

#[test]
fn infinite_constants_are_emitted_as_paths() {
    let g = Builder::new().model(Infinite).render().unwrap();
    assert!(
        g[0].contents.contains("f64::NEG_INFINITY"),
        "{}",
        g[0].contents
    );
}

#[test]
fn large_graphs_are_split_into_pieces_that_carry_values_through_a_workspace() {
    let m = Synthetic {
        nx: 4,
        nu: 2,
        layers: 3,
    };
    let g = Builder::new().model(m).split(50).render().unwrap();
    let r = &g[0].report;
    assert_eq!(r.pieces, r.statements_f_jac.div_ceil(50));
    assert!(r.workspace > 0);
    assert!(g[0].contents.contains("#[inline(never)]"));
    assert!(g[0].contents.contains("fn f_jac_part_1<const FMA: bool>("));
    let unsplit = Builder::new()
        .model(Synthetic {
            nx: 4,
            nu: 2,
            layers: 3,
        })
        .render()
        .unwrap();
    assert_eq!(unsplit[0].report.pieces, 1);
    assert_eq!(unsplit[0].report.ops_f_jac, r.ops_f_jac);
}

#[test]
fn integrator_options_set_the_discrete_model_defaults() {
    let g = Builder::new()
        .model(ScalarSystem)
        .integrator(Integrator::Euler)
        .substeps(3)
        .render()
        .unwrap();
    let text = &g[0].contents;
    assert!(
        text.contains("pub const SCHEME: ::gnms_solver::Scheme = ::gnms_solver::Scheme::Euler;")
    );
    assert!(text.contains("pub const SUBSTEPS: usize = 3;"));
    assert!(text.contains("impl ::gnms_solver::ContinuousModel<1, 1> for ScalarModel"));
}

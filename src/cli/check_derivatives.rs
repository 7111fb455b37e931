//! `gnms check-derivatives MODEL [--samples S] [--seed N] [--json PATH|-]`: checks a shipped model's
//! generated code against independent references at S seeded random points.
//!
//! Points are drawn uniformly from a box centred at zero with the half-widths of [`Spec`] (documented per
//! model below). Four comparisons, each reported as the largest absolute error and the largest relative
//! error |a - b| / max(|b|, 1) (relative to the reference, absolute where the reference is below 1):
//!
//! - `f_vs_f64`: the generated `f` against the generic model evaluated on `f64`;
//! - `jac_vs_dual`: the generated A_c, B_c against the generic model on num-dual's `Dual64` at run time
//!   (one pass per input direction);
//! - `jac_vs_fd`: the generated A_c, B_c against central differences of the generic `f64` model;
//! - `step_jac_vs_fd`: the discrete A_n, B_n (the generated model in the solver's integrator, the
//!   Builder's scheme and sub-steps, dt = 0.01 s, HyQ 1 ms) against central differences of the
//!   discrete step F.
//!
//! Central differences use the step h_j = 1e-6 max(1, |z_j|) on input j; their error is about
//! h^2 |f'''| / 6 + eps |f| / h, i.e. 1e-9 to 1e-8 on these models.

use super::CliResult;
use gnms_codegen::models::{CartPole, ScalarSystem};
use gnms_codegen::GenericModel;
use gnms_generated::{arm6, cartpole, cartpole_split, double_pendulum, hyq, scalar};
use gnms_solver::{ContinuousModel, DiscreteDynamics};
use nalgebra::{SMatrix, SVector};
use num_dual::Dual64;

/// Models this command knows.
const MODELS: &[&str] = &[
    "scalar",
    "cartpole",
    "cartpole_split",
    "hyq",
    "arm6",
    "double_pendulum",
];

/// Where the robots' model files are (their generic dynamics are read from the URDF at run time).
const MODELS_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/models");

/// Control interval of the discrete check.
const DT: f64 = 0.01;

/// HyQ's control interval in the discrete check: the trot problem's 1 ms. Its stiff contact springs
/// and light shanks make one RK4 step of 10 ms unstable (the step grows by 1e14), so differences of
/// F there would check nothing.
const DT_HYQ: f64 = 0.001;

#[derive(clap::Args)]
pub struct CheckDerivativesArgs {
    /// Shipped model: scalar, cartpole, cartpole_split, hyq, arm6 or double_pendulum.
    pub model: String,
    /// Number of random states/controls.
    #[arg(long, default_value_t = 100)]
    pub samples: usize,
    /// Seed of the random points.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write the result as JSON to PATH (`-`: standard output) instead of a table.
    #[arg(long)]
    pub json: Option<String>,
}

/// Largest errors of one comparison.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct Errors {
    pub max_abs: f64,
    pub max_rel: f64,
}

impl Errors {
    /// Folds in `a` (checked) against `b` (reference); a NaN makes both errors NaN.
    fn add(&mut self, a: f64, b: f64) {
        let abs = (a - b).abs();
        let rel = abs / b.abs().max(1.0);
        if abs.is_nan() {
            self.max_abs = f64::NAN;
            self.max_rel = f64::NAN;
        } else if !self.max_abs.is_nan() {
            self.max_abs = self.max_abs.max(abs);
            self.max_rel = self.max_rel.max(rel);
        }
    }
}

/// The JSON result.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct Report {
    pub model: String,
    pub samples: usize,
    pub f_vs_f64: Errors,
    pub jac_vs_dual: Errors,
    pub jac_vs_fd: Errors,
    pub step_jac_vs_fd: Errors,
}

/// SplitMix64: a small, seeded, platform-independent generator for the sample points.
struct Rng(u64);

impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

type GenF<const NX: usize, const NU: usize> = fn(&[f64; NX], &[f64; NU], &mut [f64; NX]);

/// One shipped model: its generic source, its generated code and the sampling box.
struct Spec<'a, M, C, const NX: usize, const NU: usize> {
    generic: &'a M,
    f: GenF<NX, NU>,
    continuous: C,
    discrete: &'a dyn DiscreteDynamics<NX, NU>,
    /// Centre of the sampling box of the states (controls: centred at zero).
    centre_x: [f64; NX],
    /// Half-widths of the sampling box of the states and of the controls.
    half_x: [f64; NX],
    half_u: [f64; NU],
}

fn fd_step(z: f64) -> f64 {
    1e-6 * z.abs().max(1.0)
}

fn check<M: GenericModel, C: ContinuousModel<NX, NU>, const NX: usize, const NU: usize>(
    name: &str,
    spec: Spec<'_, M, C, NX, NU>,
    samples: usize,
    seed: u64,
) -> Report {
    let mut rng = Rng(seed);
    let mut r = Report {
        model: name.to_string(),
        samples,
        f_vs_f64: Errors::default(),
        jac_vs_dual: Errors::default(),
        jac_vs_fd: Errors::default(),
        step_jac_vs_fd: Errors::default(),
    };
    let generic_f = |z: &[f64]| {
        let mut xdot = vec![0.0; NX];
        spec.generic.eval(&z[..NX], &z[NX..], &mut xdot);
        xdot
    };
    for _ in 0..samples {
        let mut x = [0.0; NX];
        let mut u = [0.0; NU];
        for ((v, h), c) in x.iter_mut().zip(&spec.half_x).zip(&spec.centre_x) {
            *v = c + h * (2.0 * rng.uniform() - 1.0);
        }
        for (v, h) in u.iter_mut().zip(&spec.half_u) {
            *v = h * (2.0 * rng.uniform() - 1.0);
        }
        let z: Vec<f64> = x.iter().chain(&u).copied().collect();

        let mut fg = [0.0; NX];
        (spec.f)(&x, &u, &mut fg);
        for (a, b) in fg.iter().zip(generic_f(&z)) {
            r.f_vs_f64.add(*a, b);
        }

        let (xs, us) = (SVector::<f64, NX>::from(x), SVector::<f64, NU>::from(u));
        let mut a_c = SMatrix::<f64, NX, NX>::zeros();
        let mut b_c = SMatrix::<f64, NX, NU>::zeros();
        spec.continuous.f_jac(&xs, &us, &mut a_c, &mut b_c);
        let generated = |i: usize, j: usize| {
            if j < NX {
                a_c[(i, j)]
            } else {
                b_c[(i, j - NX)]
            }
        };

        for j in 0..NX + NU {
            let d: Vec<Dual64> = z
                .iter()
                .enumerate()
                .map(|(k, &v)| Dual64::new(v, if k == j { 1.0 } else { 0.0 }))
                .collect();
            let mut out = vec![Dual64::from_re(0.0); NX];
            spec.generic.eval(&d[..NX], &d[NX..], &mut out);
            let h = fd_step(z[j]);
            let (mut zp, mut zm) = (z.clone(), z.clone());
            zp[j] += h;
            zm[j] -= h;
            let (fp, fm) = (generic_f(&zp), generic_f(&zm));
            for i in 0..NX {
                r.jac_vs_dual.add(generated(i, j), out[i].eps);
                r.jac_vs_fd
                    .add(generated(i, j), (fp[i] - fm[i]) / (2.0 * h));
            }
        }

        let mut a_n = SMatrix::<f64, NX, NX>::zeros();
        let mut b_n = SMatrix::<f64, NX, NU>::zeros();
        spec.discrete
            .step_with_sensitivities(0, &xs, &us, &mut a_n, &mut b_n);
        for j in 0..NX + NU {
            let h = fd_step(z[j]);
            let (mut xp, mut up, mut xm, mut um) = (xs, us, xs, us);
            if j < NX {
                xp[j] += h;
                xm[j] -= h;
            } else {
                up[j - NX] += h;
                um[j - NX] -= h;
            }
            let fp = spec.discrete.step(0, &xp, &up);
            let fm = spec.discrete.step(0, &xm, &um);
            for i in 0..NX {
                let exact = if j < NX {
                    a_n[(i, j)]
                } else {
                    b_n[(i, j - NX)]
                };
                r.step_jac_vs_fd.add(exact, (fp[i] - fm[i]) / (2.0 * h));
            }
        }
    }
    r
}

/// Runs the check of the named model (one of [`MODELS`]).
pub fn check_model(
    model: &str,
    samples: usize,
    seed: u64,
) -> Result<Report, Box<dyn std::error::Error>> {
    let unknown = || {
        format!(
            "unknown model {model:?}; shipped models: {}",
            MODELS.join(", ")
        )
    };
    Ok(match model {
        "scalar" => {
            let discrete = scalar::discrete(DT)?;
            let spec = Spec {
                generic: &ScalarSystem,
                f: scalar::f,
                continuous: scalar::ScalarModel,
                discrete: &discrete,
                // |x| <= 2, |u| <= 5: around the paper's x(0) = 1.5 and target 0.
                centre_x: [0.0],
                half_x: [2.0],
                half_u: [5.0],
            };
            check(model, spec, samples, seed)
        }
        "cartpole" | "cartpole_split" => {
            let generic = CartPole::default();
            // |p| <= 2 m, |theta| <= pi, |p'|, |theta'| <= 3, |F| <= 5 N.
            let (half_x, half_u) = ([2.0, std::f64::consts::PI, 3.0, 3.0], [5.0]);
            if model == "cartpole" {
                let discrete = cartpole::discrete(DT)?;
                let spec = Spec {
                    generic: &generic,
                    f: cartpole::f,
                    continuous: cartpole::CartpoleModel,
                    discrete: &discrete,
                    centre_x: [0.0; 4],
                    half_x,
                    half_u,
                };
                check(model, spec, samples, seed)
            } else {
                let discrete = cartpole_split::discrete(DT)?;
                let spec = Spec {
                    generic: &generic,
                    f: cartpole_split::f,
                    continuous: cartpole_split::CartpoleSplitModel,
                    discrete: &discrete,
                    centre_x: [0.0; 4],
                    half_x,
                    half_u,
                };
                check(model, spec, samples, seed)
            }
        }
        "hyq" => {
            let generic = shipped_robot("hyq")?;
            let discrete = hyq::discrete(DT_HYQ)?;
            let (centre_x, half_x) = hyq_box(&generic)?;
            let spec = Spec {
                generic: &generic,
                f: hyq::f,
                continuous: hyq::HyqModel,
                discrete: &discrete,
                centre_x,
                half_x,
                // Joint torques up to 50 N m (the standing torques are below 40 N m).
                half_u: [50.0; 12],
            };
            check(model, spec, samples, seed)
        }
        "arm6" => {
            let generic = shipped_robot("arm6")?;
            let discrete = arm6::discrete(DT)?;
            // Joint angles |q| <= pi, rates <= 2 rad/s, torques <= 20 N m.
            let mut half_x = [std::f64::consts::PI; 12];
            half_x[6..].fill(2.0);
            let spec = Spec {
                generic: &generic,
                f: arm6::f,
                continuous: arm6::Arm6Model,
                discrete: &discrete,
                centre_x: [0.0; 12],
                half_x,
                half_u: [20.0; 6],
            };
            check(model, spec, samples, seed)
        }
        "double_pendulum" => {
            let generic = shipped_robot("double_pendulum")?;
            let discrete = double_pendulum::discrete(DT)?;
            // |angles| <= pi, rates <= 3 rad/s, torques <= 2 N m.
            let pi = std::f64::consts::PI;
            let spec = Spec {
                generic: &generic,
                f: double_pendulum::f,
                continuous: double_pendulum::DoublePendulumModel,
                discrete: &discrete,
                centre_x: [0.0; 4],
                half_x: [pi, pi, 3.0, 3.0],
                half_u: [2.0; 2],
            };
            check(model, spec, samples, seed)
        }
        _ => return Err(unknown().into()),
    })
}

/// The generic model a shipped robot was generated from (same file, same snapped rotations).
fn shipped_robot(name: &str) -> Result<gnms_codegen::rbd::Robot, Box<dyn std::error::Error>> {
    Ok(gnms_codegen::shipped::robot(
        std::path::Path::new(MODELS_DIR),
        name,
    )?)
}

/// HyQ's sampling box: around the standing posture of the trot problem with the trunk at the height
/// where the lowest foot touches the ground, so that the contact springs and dampers are sampled from
/// lifted feet to feet a few centimetres into the ground (the exponential springs make deeper
/// points meaningless: 10 cm deep, a foot carries 5e6 N): trunk height +-2 cm, Euler angles
/// +-0.05 rad, joints +-0.1 rad, trunk rates +-0.5 (rad)/s, joint rates +-2 rad/s.
fn hyq_box(
    robot: &gnms_codegen::rbd::Robot,
) -> Result<([f64; 36], [f64; 36]), Box<dyn std::error::Error>> {
    use gnms::paper::trot::{foot_positions, FRONT_STAND, HIND_STAND, Q};
    let mut centre = [0.0; 36];
    for leg in 0..4 {
        let stand = if leg < 2 { FRONT_STAND } else { HIND_STAND };
        centre[Q + 3 * leg..Q + 3 * leg + 3].copy_from_slice(&stand);
    }
    let lowest = foot_positions(robot, &nalgebra::SVector::from(centre))?
        .iter()
        .map(|p| p[2])
        .fold(f64::INFINITY, f64::min);
    centre[5] = -lowest;
    let mut half = [0.0; 36];
    half[..3].fill(0.05);
    half[3..5].fill(0.5);
    half[5] = 0.02;
    half[6..18].fill(0.1);
    half[18..24].fill(0.5);
    half[24..].fill(2.0);
    Ok((centre, half))
}

pub fn run(args: CheckDerivativesArgs) -> CliResult {
    if args.samples == 0 {
        return Err("--samples must be at least 1".into());
    }
    let report = check_model(&args.model, args.samples, args.seed)?;
    match args.json.as_deref() {
        Some("-") => println!("{}", serde_json::to_string_pretty(&report)?),
        Some(path) => std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .map_err(|e| format!("cannot write {path}: {e}"))?,
        None => {
            println!(
                "model {} over {} samples (seed {}):",
                report.model, report.samples, args.seed
            );
            for (what, e) in [
                ("generated f vs generic f64", report.f_vs_f64),
                ("generated A_c,B_c vs num-dual", report.jac_vs_dual),
                ("generated A_c,B_c vs central differences", report.jac_vs_fd),
                (
                    "discrete A_n,B_n vs central differences of F",
                    report.step_jac_vs_fd,
                ),
            ] {
                println!(
                    "  {what:<46} max abs {:.3e}  max rel {:.3e}",
                    e.max_abs, e.max_rel
                );
            }
        }
    }
    Ok(())
}

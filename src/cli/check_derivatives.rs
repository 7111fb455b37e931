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
//!   Builder's scheme and sub-steps, dt = 0.01 s) against central differences of the discrete step F.
//!
//! Central differences use the step h_j = 1e-6 max(1, |z_j|) on input j; their error is about
//! h^2 |f'''| / 6 + eps |f| / h, i.e. 1e-9 to 1e-8 on these models.

use super::CliResult;
use gnms_codegen::models::{CartPole, ScalarSystem};
use gnms_codegen::GenericModel;
use gnms_generated::{cartpole, cartpole_split, scalar};
use gnms_solver::{ContinuousModel, DiscreteDynamics};
use nalgebra::{SMatrix, SVector};
use num_dual::Dual64;

/// Models this command knows.
const MODELS: &[&str] = &["scalar", "cartpole", "cartpole_split"];

/// Control interval of the discrete check.
const DT: f64 = 0.01;

#[derive(clap::Args)]
pub struct CheckDerivativesArgs {
    /// Shipped model: scalar, cartpole or cartpole_split.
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
        for (v, h) in x.iter_mut().zip(&spec.half_x) {
            *v = h * (2.0 * rng.uniform() - 1.0);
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
                    half_x,
                    half_u,
                };
                check(model, spec, samples, seed)
            }
        }
        _ => return Err(unknown().into()),
    })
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

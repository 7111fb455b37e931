//! The `Builder`: what a `build.rs` calls, in the style of prost-build.
//!
//! ```no_run
//! // build.rs
//! use gnms_codegen::{models::CartPole, Builder, Integrator};
//! fn main() -> Result<(), Box<dyn std::error::Error>> {
//!     Builder::new()
//!         .model(CartPole::default())
//!         .integrator(Integrator::Rk4)
//!         .substeps(2)
//!         .generate()?; // writes $OUT_DIR/cartpole.rs
//!     Ok(())
//! }
//! // lib.rs: pub mod cartpole { include!(concat!(env!("OUT_DIR"), "/cartpole.rs")); }
//! ```
//!
//! Each model becomes one file `<name>.rs` with `NX`, `NU`, `f`, `jac`, `f_jac`, a unit type
//! `<Name>Model` implementing `gnms_solver::ContinuousModel<NX, NU>`, and `discrete(dt)`, which wraps it
//! in the solver's integrator with the Builder's scheme and sub-steps. The file has no inner attributes,
//! so it can be `include!`d, and depends only on `gnms_solver` and `nalgebra`. The output is a pure
//! function of the models and options: regenerating gives identical bytes.

use crate::derive::{self, Layout, Seeding};
use crate::emit::{self, Block, FunctionStats};
use crate::trace::{Graph, Operand, TraceError};
use crate::GenericModel;
use proc_macro2::Literal;
use quote::{format_ident, quote};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The explicit scheme of the discrete model the generated `discrete(dt)` builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Integrator {
    Euler,
    Rk4,
}

/// Default number of statements per emitted function before splitting. Chosen by measurement (README,
/// "Code generation"): at opt-level 3, pieces of this size compile in roughly linear total time, while
/// the per-call overhead of the pieces stays negligible; far below the ~7,000 statements at which full
/// debug info crashes LLVM.
pub const DEFAULT_SPLIT: usize = 2000;

/// States per call of an emitted model's `f_jac_block` in its `ContinuousModel::f_jac_block`: the
/// solver hands over blocks of 4 stages (its linearisation pipeline's block), the lanes of one
/// call of the emitted lane instance.
const F_JAC_BLOCK: usize = 4;

/// Why generation failed.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    #[error(
        "no output directory: set one with Builder::out_dir or run from a build script (OUT_DIR)"
    )]
    NoOutDir,
    #[error("cannot write to output directory {path}: {source}")]
    OutDir {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("no models given to the Builder")]
    NoModels,
    #[error("model name {name:?} is not a snake-case Rust identifier")]
    InvalidName { name: String },
    #[error("two models are named {name:?}")]
    DuplicateName { name: String },
    #[error("model {model}: {detail}")]
    Dimensions { model: String, detail: String },
    #[error(
        "model {model}: no output depends on any state or control (the dynamics are constant)"
    )]
    Independent { model: String },
    #[error("model {model}: the dynamics contain a NaN constant")]
    NanConstant { model: String },
    #[error("model {model}: tracing failed: {source}")]
    Trace { model: String, source: TraceError },
    #[error("model {model}: the model's eval panicked while tracing: {message}")]
    Panicked { model: String, message: String },
    #[error("invalid Builder option: {0}")]
    Option(String),
    #[error("robot model file {path}: {message}")]
    ModelFile { path: String, message: String },
    #[error("model {model}: internal error formatting the emitted code: {source}")]
    Format { model: String, source: syn::Error },
}

/// What generation produced for one model.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ModelReport {
    pub name: String,
    /// The generated file's name (`<name>.rs`).
    pub file: String,
    pub nx: usize,
    pub nu: usize,
    /// Inputs of the generated functions (nx + nu).
    pub inputs: usize,
    /// Outputs of `f_jac`: nx + nx^2 + nx nu.
    pub outputs: usize,
    /// Operations the traced code performed (f and all Jacobian columns), before any simplification.
    pub ops_recorded: usize,
    /// Operations of `f` after simplification and dead-code removal.
    pub ops_f: usize,
    /// Operations of `f_jac` after simplification and dead-code removal.
    pub ops_f_jac: usize,
    /// Operations of `jac` when emitted on its own (`None`: `jac` calls `f_jac`, which it would share
    /// more than 75% of the work with).
    pub ops_jac: Option<usize>,
    /// Statements `f_jac` is emitted as (after folding negations and fusing multiply-adds), and how
    /// many of them are multiply-adds.
    pub statements_f_jac: usize,
    pub fused_f_jac: usize,
    /// Structurally non-zero entries of A_c (of nx^2) and B_c (of nx nu).
    pub nnz_a: usize,
    pub nnz_b: usize,
    /// Pieces `f_jac` was split into, and values carried between them.
    pub pieces: usize,
    pub workspace: usize,
    /// Jacobian columns that `f_jac` finishes with its solve kernel (a model's deferred solve,
    /// [`crate::DeferredSolve`]; 0 without one), and the kernel's statements per column. Without a
    /// kernel those solves are part of the straight-line statements and operations above.
    pub solve_columns: usize,
    pub solve_statements: usize,
    /// Comparisons on traced values (frozen at the trace point); non-zero means the model branches.
    pub frozen_comparisons: usize,
    /// Lines and bytes of the generated file.
    pub lines: usize,
    pub bytes: usize,
    /// Wall time of tracing, emitting and formatting (seconds).
    pub generation_seconds: f64,
}

/// Object-safe view of a [`GenericModel`], so that models of different types can be queued.
trait Queued {
    fn name(&self) -> String;
    fn nx(&self) -> usize;
    fn nu(&self) -> usize;
    fn positions(&self) -> usize;
    fn trace_point(&self) -> Vec<f64>;
    fn trace_f(&self, point: &[f64]) -> Result<Graph, TraceError>;
    fn trace_f_jac(&self, point: &[f64], seeding: Seeding) -> Result<Graph, TraceError>;
    fn trace_f_jac_deferred(
        &self,
        point: &[f64],
    ) -> Result<Option<(Graph, crate::DeferredSolve)>, TraceError>;
}

impl<M: GenericModel> Queued for M {
    fn name(&self) -> String {
        GenericModel::name(self).to_string()
    }
    fn nx(&self) -> usize {
        GenericModel::nx(self)
    }
    fn nu(&self) -> usize {
        GenericModel::nu(self)
    }
    fn positions(&self) -> usize {
        GenericModel::positions(self)
    }
    fn trace_point(&self) -> Vec<f64> {
        GenericModel::trace_point(self)
    }
    fn trace_f(&self, point: &[f64]) -> Result<Graph, TraceError> {
        derive::trace_f(self, point)
    }
    fn trace_f_jac(&self, point: &[f64], seeding: Seeding) -> Result<Graph, TraceError> {
        derive::trace_f_jac(self, point, seeding)
    }
    fn trace_f_jac_deferred(
        &self,
        point: &[f64],
    ) -> Result<Option<(Graph, crate::DeferredSolve)>, TraceError> {
        derive::trace_f_jac_deferred(self, point)
    }
}

/// Configures and runs code generation.
pub struct Builder<'a> {
    models: Vec<Box<dyn Queued + 'a>>,
    out_dir: Option<PathBuf>,
    integrator: Integrator,
    substeps: usize,
    split: usize,
    seeding: Seeding,
    refresh_hint: Option<String>,
}

impl Default for Builder<'_> {
    fn default() -> Self {
        Self::new()
    }
}

/// One generated file, before it is written.
#[derive(Debug, Clone)]
pub struct Generated {
    pub file: String,
    pub contents: String,
    pub report: ModelReport,
}

impl<'a> Builder<'a> {
    /// No models; output to `OUT_DIR`; RK4 with one sub-step; split at [`DEFAULT_SPLIT`] statements.
    pub fn new() -> Self {
        Builder {
            models: Vec::new(),
            out_dir: None,
            integrator: Integrator::Rk4,
            substeps: 1,
            split: DEFAULT_SPLIT,
            seeding: Seeding::Chunks8,
            refresh_hint: None,
        }
    }

    /// Adds a model; its `name()` names the file, the module and the model type.
    pub fn model(mut self, model: impl GenericModel + 'a) -> Self {
        self.models.push(Box::new(model));
        self
    }

    /// Where the files go (default: the `OUT_DIR` of the running build script). Created if missing.
    pub fn out_dir(mut self, dir: impl AsRef<Path>) -> Self {
        self.out_dir = Some(dir.as_ref().to_path_buf());
        self
    }

    /// Default scheme of the generated `discrete(dt)`.
    pub fn integrator(mut self, integrator: Integrator) -> Self {
        self.integrator = integrator;
        self
    }

    /// Default sub-steps per control interval of the generated `discrete(dt)` (at least 1).
    pub fn substeps(mut self, substeps: usize) -> Self {
        self.substeps = substeps;
        self
    }

    /// Largest number of statements in one emitted function (at least 1).
    pub fn split(mut self, statements: usize) -> Self {
        self.split = statements;
        self
    }

    /// How the Jacobian directions are traced (the generated code is equivalent either way).
    pub fn seeding(mut self, seeding: Seeding) -> Self {
        self.seeding = seeding;
        self
    }

    /// A command printed in each file's header that regenerates it.
    pub fn refresh_hint(mut self, command: impl Into<String>) -> Self {
        self.refresh_hint = Some(command.into());
        self
    }

    /// Generates every model without writing anything.
    pub fn render(&self) -> Result<Vec<Generated>, BuildError> {
        if self.models.is_empty() {
            return Err(BuildError::NoModels);
        }
        if self.substeps == 0 {
            return Err(BuildError::Option("substeps must be at least 1".into()));
        }
        if self.split == 0 {
            return Err(BuildError::Option(
                "split must be at least 1 statement".into(),
            ));
        }
        let mut names: Vec<String> = Vec::new();
        let mut out = Vec::new();
        for m in &self.models {
            let name = m.name();
            if !emit::valid_module_name(&name) {
                return Err(BuildError::InvalidName { name });
            }
            if names.contains(&name) {
                return Err(BuildError::DuplicateName { name });
            }
            names.push(name.clone());
            out.push(self.render_one(m.as_ref(), &name)?);
        }
        Ok(out)
    }

    /// Generates every model into the output directory and returns the reports. A file whose
    /// contents are unchanged is not rewritten (so that its timestamp does not trigger rebuilds).
    pub fn generate(&self) -> Result<Vec<ModelReport>, BuildError> {
        let dir = match &self.out_dir {
            Some(d) => d.clone(),
            None => std::env::var_os("OUT_DIR")
                .map(PathBuf::from)
                .ok_or(BuildError::NoOutDir)?,
        };
        let generated = self.render()?;
        std::fs::create_dir_all(&dir).map_err(|source| BuildError::OutDir {
            path: dir.clone(),
            source,
        })?;
        let mut reports = Vec::with_capacity(generated.len());
        for g in generated {
            let path = dir.join(&g.file);
            let same = std::fs::read(&path).is_ok_and(|old| old == g.contents.as_bytes());
            if !same {
                std::fs::write(&path, &g.contents).map_err(|source| BuildError::OutDir {
                    path: path.clone(),
                    source,
                })?;
            }
            log::info!(
                "generated {} ({} ops in f_jac, {} lines) in {:.3} s",
                path.display(),
                g.report.ops_f_jac,
                g.report.lines,
                g.report.generation_seconds
            );
            reports.push(g.report);
        }
        Ok(reports)
    }

    fn render_one(&self, m: &dyn Queued, name: &str) -> Result<Generated, BuildError> {
        let start = Instant::now();
        let (nx, nu) = (m.nx(), m.nu());
        let dims = |detail: String| BuildError::Dimensions {
            model: name.to_string(),
            detail,
        };
        if nx == 0 {
            return Err(dims("a model needs at least one state (nx = 0)".into()));
        }
        let positions = m.positions();
        if positions > nx {
            return Err(dims(format!(
                "positions() = {positions} exceeds the {nx} states"
            )));
        }
        let point = m.trace_point();
        if point.len() != nx + nu {
            return Err(dims(format!(
                "trace_point() has {} entries, nx + nu = {}",
                point.len(),
                nx + nu
            )));
        }
        fn traced_as<R>(
            name: &str,
            f: &dyn Fn() -> Result<R, TraceError>,
        ) -> Result<R, BuildError> {
            match catch_unwind(AssertUnwindSafe(f)) {
                Ok(Ok(g)) => Ok(g),
                Ok(Err(TraceError::NanConstant)) => Err(BuildError::NanConstant {
                    model: name.to_string(),
                }),
                Ok(Err(source)) => Err(BuildError::Trace {
                    model: name.to_string(),
                    source,
                }),
                Err(panic) => Err(BuildError::Panicked {
                    model: name.to_string(),
                    message: panic
                        .downcast_ref::<String>()
                        .cloned()
                        .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                        .unwrap_or_default(),
                }),
            }
        }
        let traced = |f: &dyn Fn() -> Result<Graph, TraceError>| traced_as(name, f);
        let layout = Layout { nx, nu };
        let f_graph = traced(&|| m.trace_f(&point))?;
        let full = traced(&|| m.trace_f_jac(&point, self.seeding))?;
        if full.outputs().len() != layout.len() || f_graph.outputs().len() != nx {
            return Err(dims(format!(
                "eval produced {} outputs, expected {}",
                full.outputs().len(),
                layout.len()
            )));
        }
        if !(0..nx).any(|i| f_graph.output_depends_on_input(i)) {
            return Err(BuildError::Independent {
                model: name.to_string(),
            });
        }
        let all: Vec<usize> = (0..layout.len()).collect();
        // With a deferred solve, f_jac is the graph up to the solves (plus the factor) and a kernel.
        let deferred = traced_as(name, &|| m.trace_f_jac_deferred(&point))?;
        let (f_jac, plan) = match deferred {
            Some((g, spec)) => {
                if spec.n == 0 || spec.row + spec.n > nx {
                    return Err(dims(format!(
                        "deferred solve of {} unknowns at row {} does not fit {nx} states",
                        spec.n, spec.row
                    )));
                }
                if g.outputs().len() != layout.len() + spec.factor_len() {
                    return Err(dims(format!(
                        "eval_jacobian_rhs produced {} outputs, expected {}",
                        g.outputs().len(),
                        layout.len() + spec.factor_len()
                    )));
                }
                let g = g.pruned(&(0..g.outputs().len()).collect::<Vec<_>>());
                let plan = emit::SolvePlan::new(spec, &g, layout);
                (g, Some(plan))
            }
            None => (full.pruned(&all), None),
        };
        let f_only = f_graph.pruned(&(0..nx).collect::<Vec<_>>());
        let jac_idx: Vec<usize> = layout.a().chain(layout.b()).collect();
        let jac_only = full.pruned(&jac_idx);
        // A separate `jac` duplicates its code (compile time grows with it) to save f_jac's share of f:
        // worth it only when that share is at least a quarter.
        // (With a deferred solve `jac` would need the kernel too: it calls f_jac.)
        let separate_jac = plan.is_none() && jac_only.op_count() * 4 <= f_jac.op_count() * 3;
        let nnz = |range: std::ops::Range<usize>| {
            range
                .filter(|&k| !matches!(full.outputs()[k], Operand::Const(c) if c == 0.0))
                .count()
        };
        let (nnz_a, nnz_b) = (nnz(layout.a()), nnz(layout.b()));

        let (f_items, f_stats) = emit::function(
            "f",
            " x' = f(x, u).",
            &f_only,
            layout,
            &[Block::F],
            self.split,
            None,
            false,
        );
        let (f_jac_items, f_jac_stats) = emit::function(
            "f_jac",
            " f(x, u) with A_c = df/dx and B_c = df/du (column-major: `a[j][i]` = df_i/dx_j).",
            &f_jac,
            layout,
            if plan.is_some() {
                &[Block::F, Block::A, Block::B, Block::Factor]
            } else {
                &[Block::F, Block::A, Block::B]
            },
            self.split,
            plan.as_ref(),
            true,
        );
        let nxl = Literal::usize_unsuffixed(nx);
        let nul = Literal::usize_unsuffixed(nu);
        let positions_fn = (positions > 0).then(|| {
            let p = Literal::usize_unsuffixed(positions);
            quote! {
                fn positions(&self) -> usize {
                    #p
                }
            }
        });
        let rate_rows_const = rate_rows(full.outputs(), layout).map(|(first, count, source)| {
            let (first, count, source) = (
                Literal::usize_unsuffixed(first),
                Literal::usize_unsuffixed(count),
                Literal::usize_unsuffixed(source),
            );
            quote! {
                const RATE_ROWS: ::gnms_solver::RateRows = ::gnms_solver::RateRows {
                    first: #first,
                    count: #count,
                    source: #source,
                };
            }
        });
        // Blocks of stages, contiguous (`f_jac_block`) or scattered (`f_jac_scattered`, the solver's
        // lockstep rollouts), through the free `f_jac_block`'s lanes (the rest one by one).
        let f_jac_block_fn = f_jac_stats.block.then(|| {
            let k = Literal::usize_unsuffixed(F_JAC_BLOCK);
            quote! {
                fn f_jac_block(
                    &self,
                    x: &[::nalgebra::SVector<f64, #nxl>],
                    u: &[::nalgebra::SVector<f64, #nul>],
                    xdot: &mut [::nalgebra::SVector<f64, #nxl>],
                    a_c: &mut [::nalgebra::SMatrix<f64, #nxl, #nxl>],
                    b_c: &mut [::nalgebra::SMatrix<f64, #nxl, #nul>],
                ) {
                    let (xk, x_rest) = x.as_chunks::<#k>();
                    let (uk, u_rest) = u.as_chunks::<#k>();
                    let (fk, f_rest) = xdot.as_chunks_mut::<#k>();
                    let (ak, a_rest) = a_c.as_chunks_mut::<#k>();
                    let (bk, b_rest) = b_c.as_chunks_mut::<#k>();
                    for ((x, u), ((f, a), b)) in xk.iter().zip(uk).zip(fk.iter_mut().zip(ak).zip(bk)) {
                        f_jac_block(
                            x.each_ref().map(|v| &v.data.0[0]),
                            u.each_ref().map(|v| &v.data.0[0]),
                            f.each_mut().map(|v| &mut v.data.0[0]),
                            a.each_mut().map(|m| &mut m.data.0),
                            b.each_mut().map(|m| &mut m.data.0),
                        );
                    }
                    let rest = f_rest.iter_mut().zip(a_rest).zip(b_rest);
                    for ((x, u), ((f, a), b)) in x_rest.iter().zip(u_rest).zip(rest) {
                        *f = self.f_jac(x, u, a, b);
                    }
                }
                fn f_jac_scattered(
                    &self,
                    x: &[&::nalgebra::SVector<f64, #nxl>],
                    u: &[&::nalgebra::SVector<f64, #nul>],
                    xdot: &mut [&mut ::nalgebra::SVector<f64, #nxl>],
                    a_c: &mut [&mut ::nalgebra::SMatrix<f64, #nxl, #nxl>],
                    b_c: &mut [&mut ::nalgebra::SMatrix<f64, #nxl, #nul>],
                ) {
                    let (xk, x_rest) = x.as_chunks::<#k>();
                    let (uk, u_rest) = u.as_chunks::<#k>();
                    let (fk, f_rest) = xdot.as_chunks_mut::<#k>();
                    let (ak, a_rest) = a_c.as_chunks_mut::<#k>();
                    let (bk, b_rest) = b_c.as_chunks_mut::<#k>();
                    for ((x, u), ((f, a), b)) in xk.iter().zip(uk).zip(fk.iter_mut().zip(ak).zip(bk)) {
                        f_jac_block(
                            x.map(|v| &v.data.0[0]),
                            u.map(|v| &v.data.0[0]),
                            f.each_mut().map(|v| &mut v.data.0[0]),
                            a.each_mut().map(|m| &mut m.data.0),
                            b.each_mut().map(|m| &mut m.data.0),
                        );
                    }
                    let rest = f_rest.iter_mut().zip(a_rest).zip(b_rest);
                    for ((x, u), ((f, a), b)) in x_rest.iter().zip(u_rest).zip(rest) {
                        **f = self.f_jac(x, u, a, b);
                    }
                }
            }
        });
        let jac_doc = " A_c = df/dx and B_c = df/du (column-major: `a[j][i]` = df_i/dx_j).";
        let (jac_items, jac_stats): (_, Option<FunctionStats>) = if separate_jac {
            let (items, stats) = emit::function(
                "jac",
                jac_doc,
                &jac_only,
                layout,
                &[Block::A, Block::B],
                self.split,
                None,
                false,
            );
            (items, Some(stats))
        } else {
            let doc = format!("{jac_doc} Calls `f_jac`, whose work it shares almost entirely.");
            (
                quote! {
                    #[doc = #doc]
                    pub fn jac(x: &[f64; #nxl], u: &[f64; #nul], a: &mut [[f64; #nxl]; #nxl], b: &mut [[f64; #nxl]; #nul]) {
                        let mut xdot = [0.0; #nxl];
                        f_jac(x, u, &mut xdot, a, b);
                    }
                },
                None,
            )
        };

        let any_fused =
            f_stats.fused > 0 || f_jac_stats.fused > 0 || jac_stats.is_some_and(|s| s.fused > 0);
        let mut support = if any_fused {
            emit::fma_support()
        } else {
            quote!()
        };
        if f_stats.trig_inputs > 0
            || f_jac_stats.trig_inputs > 0
            || jac_stats.is_some_and(|s| s.trig_inputs > 0)
        {
            support.extend(emit::trig_support());
        }
        if f_jac_stats.block {
            support.extend(emit::lanes_support());
        }
        let ty = format_ident!("{}Model", emit::camel(name));
        let scheme = match self.integrator {
            Integrator::Euler => quote!(::gnms_solver::Scheme::Euler),
            Integrator::Rk4 => quote!(::gnms_solver::Scheme::Rk4),
        };
        let substeps = Literal::usize_unsuffixed(self.substeps);
        let ty_doc = format!(
            " The generated `{name}` model as the solver sees it: `f` and `f_jac` on nalgebra vectors, \
             writing the Jacobians straight into the caller's matrices."
        );
        let name_lit = name.to_string();
        let items = quote! {
            /// Model name.
            pub const NAME: &str = #name_lit;
            /// Number of states.
            pub const NX: usize = #nxl;
            /// Number of controls.
            pub const NU: usize = #nul;
            /// Scheme of [`discrete`] (set by the Builder).
            pub const SCHEME: ::gnms_solver::Scheme = #scheme;
            /// Sub-steps per control interval of [`discrete`] (set by the Builder).
            pub const SUBSTEPS: usize = #substeps;

            #support
            #f_items
            #jac_items
            #f_jac_items

            #[doc = #ty_doc]
            #[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
            pub struct #ty;

            impl ::gnms_solver::ContinuousModel<#nxl, #nul> for #ty {
                fn f(&self, x: &::nalgebra::SVector<f64, #nxl>, u: &::nalgebra::SVector<f64, #nul>) -> ::nalgebra::SVector<f64, #nxl> {
                    let mut xdot = ::nalgebra::SVector::<f64, #nxl>::zeros();
                    f(&x.data.0[0], &u.data.0[0], &mut xdot.data.0[0]);
                    xdot
                }

                fn f_jac(
                    &self,
                    x: &::nalgebra::SVector<f64, #nxl>,
                    u: &::nalgebra::SVector<f64, #nul>,
                    a_c: &mut ::nalgebra::SMatrix<f64, #nxl, #nxl>,
                    b_c: &mut ::nalgebra::SMatrix<f64, #nxl, #nul>,
                ) -> ::nalgebra::SVector<f64, #nxl> {
                    let mut xdot = ::nalgebra::SVector::<f64, #nxl>::zeros();
                    f_jac(&x.data.0[0], &u.data.0[0], &mut xdot.data.0[0], &mut a_c.data.0, &mut b_c.data.0);
                    xdot
                }

                #f_jac_block_fn

                #positions_fn

                #rate_rows_const
            }

            /// The discrete model over control intervals of length `dt`: [`SUBSTEPS`] steps of [`SCHEME`]
            /// with the exact sensitivities of the discrete map (the solver's integrator).
            pub fn discrete(dt: f64) -> Result<::gnms_solver::Integrated<#ty>, ::gnms_solver::IntegratorError> {
                ::gnms_solver::Integrated::new(
                    #ty,
                    ::gnms_solver::IntegratorSettings {
                        scheme: SCHEME,
                        substeps: SUBSTEPS,
                        dt,
                        sensitivity: ::gnms_solver::Sensitivity::Exact,
                    },
                )
            }
        };
        let mut header = format!(
            "// @generated by gnms-codegen from the generic model `{name}` ({nx} state(s), {nu} control(s)).\n\
             // f: {} operations; f_jac: {} operations ({} recorded before simplification),\n\
             // emitted as {} statements ({} of them multiply-adds) in {} piece(s);\n\
             // A_c has {nnz_a} of {} entries structurally non-zero, B_c {nnz_b} of {}.\n",
            f_only.op_count(),
            f_jac.op_count(),
            full.recorded_ops(),
            f_jac_stats.statements,
            f_jac_stats.fused,
            f_jac_stats.pieces,
            nx * nx,
            nx * nu,
        );
        if f_jac_stats.solve_columns > 0 {
            header.push_str(&format!(
                "// f_jac then solves {} Jacobian columns with the factored mass matrix in a kernel of {} \
                 statements per column.\n",
                f_jac_stats.solve_columns, f_jac_stats.solve_statements,
            ));
        }
        match &self.refresh_hint {
            Some(cmd) => header.push_str(&format!("// Do not edit; refresh with `{cmd}`.\n\n")),
            None => header.push_str("// Do not edit.\n\n"),
        }
        let contents = emit::format_file(&header, items).map_err(|source| BuildError::Format {
            model: name.to_string(),
            source,
        })?;
        let report = ModelReport {
            name: name.to_string(),
            file: format!("{name}.rs"),
            nx,
            nu,
            inputs: nx + nu,
            outputs: layout.len(),
            ops_recorded: full.recorded_ops(),
            ops_f: f_only.op_count(),
            ops_f_jac: f_jac.op_count(),
            ops_jac: separate_jac.then(|| jac_only.op_count()),
            statements_f_jac: f_jac_stats.statements,
            fused_f_jac: f_jac_stats.fused,
            nnz_a,
            nnz_b,
            pieces: f_jac_stats.pieces,
            workspace: f_jac_stats.workspace,
            solve_columns: f_jac_stats.solve_columns,
            solve_statements: f_jac_stats.solve_statements,
            frozen_comparisons: full.frozen_comparisons(),
            lines: contents.lines().count(),
            bytes: contents.len(),
            generation_seconds: start.elapsed().as_secs_f64(),
        };
        if report.frozen_comparisons > 0 {
            log::warn!(
                "model {name}: {} comparisons on traced values were frozen at the trace point; \
                 the generated code follows the branches taken there",
                report.frozen_comparisons
            );
        }
        Ok(Generated {
            file: report.file.clone(),
            contents,
            report,
        })
    }
}

/// The longest run of A_c's rows that are constant unit rows e_(source + i)' with consecutive
/// sources outside the run (first, count, source), as the solver's `ContinuousModel::RATE_ROWS`
/// declares them: read off the traced graph, whose outputs are constants exactly where the
/// derivative does not depend on the point (a mechanical model's q_j' = v_j).
fn rate_rows(outputs: &[Operand], layout: Layout) -> Option<(usize, usize, usize)> {
    let nx = layout.nx;
    let unit_row = |i: usize| {
        let mut source = None;
        for j in 0..nx {
            match outputs[layout.a().start + j * nx + i] {
                Operand::Const(0.0) => {}
                Operand::Const(c) if c == 1.0 && source.is_none() => source = Some(j),
                _ => return None,
            }
        }
        source
    };
    let sources: Vec<Option<usize>> = (0..nx).map(unit_row).collect();
    let mut best: Option<(usize, usize, usize)> = None;
    let mut i = 0;
    while i < nx {
        let Some(source) = sources[i] else {
            i += 1;
            continue;
        };
        let mut count = 1;
        while i + count < nx && sources[i + count] == Some(source + count) {
            count += 1;
        }
        let disjoint = source + count <= i || i + count <= source;
        if disjoint && best.is_none_or(|(_, c, _)| count > c) {
            best = Some((i, count, source));
        }
        i += count;
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The outputs of a 4-state, 1-control model whose A_c rows `rows[i]` are given as
    /// constants (Some) or a traced value (None) per column.
    fn outputs(rows: [[Option<f64>; 4]; 4]) -> Vec<Operand> {
        let layout = Layout { nx: 4, nu: 1 };
        let mut out = vec![Operand::Node(0); layout.len()];
        for (i, row) in rows.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                out[layout.a().start + j * 4 + i] = v.map_or(Operand::Node(1), Operand::Const);
            }
        }
        out
    }

    #[test]
    fn rate_rows_are_read_off_constant_unit_rows_of_a_c() {
        let layout = Layout { nx: 4, nu: 1 };
        let (o, z, t) = (Some(1.0), Some(0.0), None);
        // q0' = v0, q1' = v1: both rows, sources 2 and 3.
        let rows = [[z, z, o, z], [z, z, z, o], [t, t, t, t], [t, z, t, t]];
        assert_eq!(rate_rows(&outputs(rows), layout), Some((0, 2, 2)));
        // A traced entry (q1' = v1 + something of the state) or a constant that is not 1 ends
        // the run; the longest run is kept.
        let rows = [[z, z, o, z], [z, t, z, o], [t, t, t, t], [t, z, t, t]];
        assert_eq!(rate_rows(&outputs(rows), layout), Some((0, 1, 2)));
        let rows = [
            [z, z, Some(2.0), z],
            [z, z, z, z],
            [t, t, t, t],
            [t, z, t, t],
        ];
        assert_eq!(rate_rows(&outputs(rows), layout), None);
        // Sources that are not consecutive start a new run; a row that is its own source (or whose
        // run would overlap its sources) is no rate row of this kind.
        let rows = [[z, z, o, z], [o, z, z, z], [t, t, t, t], [t, z, t, t]];
        assert_eq!(rate_rows(&outputs(rows), layout), Some((0, 1, 2)));
        let rows = [[o, z, z, z], [t, t, t, t], [t, t, t, t], [t, z, t, t]];
        assert_eq!(rate_rows(&outputs(rows), layout), None);
    }
}

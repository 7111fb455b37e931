//! Subcommands, one module each.

use clap::{Parser, Subcommand};

mod bench;
mod check_derivatives;
mod dynamics;
mod paper;
mod solve;
mod timeline;

/// Gauss-Newton shooting methods for robot optimal control.
#[derive(Parser)]
#[command(name = "gnms", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Performance measurements of issue 6 on the generated HyQ (iteration, per-stage, rollout
    /// speed-up, Riccati and matmul GFLOP/s, generated f and Jacobians).
    Bench(bench::BenchArgs),
    /// Checks a shipped model's generated f, A_c, B_c and discrete A_n, B_n against f64, num-dual and
    /// central differences at seeded random points.
    CheckDerivatives(check_derivatives::CheckDerivativesArgs),
    /// Rigid-body dynamics (ABA, CRBA, RNEA) of a URDF or model file for states in a JSON file.
    Dynamics(dynamics::DynamicsArgs),
    /// Run algorithms of the Gauss-Newton shooting family on a model (the paper's 1-D example: `scalar`).
    Solve(solve::SolveArgs),
    /// The paper's experiments (Sec. IV): fig2, fig4, fig5, fig6, fig7 or all, into --out DIR.
    Paper(paper::PaperArgs),
}

/// Errors of the command line: the library's typed errors, plus I/O and JSON.
pub type CliResult = Result<(), Box<dyn std::error::Error>>;

pub fn run(cli: Cli) -> CliResult {
    match cli.command {
        Command::Bench(args) => bench::run(args),
        Command::CheckDerivatives(args) => check_derivatives::run(args),
        Command::Dynamics(args) => dynamics::run(args),
        Command::Solve(args) => solve::run(args),
        Command::Paper(args) => paper::run(args),
    }
}

//! Fig. 2: the paper's 1-D system (Sec. IV-A), shared by `gnms solve scalar` and `gnms paper fig2`:
//! the runs of several variants with eq. (16) measured against a reference iterated to round-off, and
//! the Fig. 2 plot.

use std::io::Write;
use std::path::Path;

use crate::handwritten::scalar;
use gnms_solver::{
    InitialGuess, LineSearch, Sensitivity, Settings, SolveResult, Solver, SolverError, Variant,
};
use plotters::prelude::*;
use serde::Serialize;

use super::common::{status_name, write_json, PaperError, PaperResult};

/// The runs of [`solve_scalar`], in the order of the variants.
pub struct ScalarRuns {
    pub results: Vec<SolveResult<1, 1>>,
    /// Eq. (16) against the same variant iterated `REFERENCE_ITERATIONS` times with zero tolerances.
    pub eq16: Vec<Option<f64>>,
}

/// Runs every variant on the 1-D problem from the shared guess with `base` settings (its variant is
/// replaced; iterates are stored for the plot and eq. (16)).
pub fn solve_scalar(
    variants: &[Variant],
    base: &Settings,
    sensitivity: Sensitivity,
) -> Result<ScalarRuns, SolverError> {
    let guess = scalar::initial_guess();
    let mut results = Vec::new();
    let mut eq16 = Vec::new();
    for &variant in variants {
        let settings = Settings {
            variant,
            // Needed for the plot and for eq. (16) against the solution; small for the 1-D example.
            store_iterates: true,
            ..base.clone()
        };
        let mut solver = Solver::new(scalar::problem_with(sensitivity)?, settings.clone())?;
        let result = solver.solve(&guess)?;
        // Eq. (16) needs U*: the same variant iterated with zero tolerances to round-off.
        let reference = Solver::new(
            scalar::problem_with(sensitivity)?,
            Settings {
                max_iterations: REFERENCE_ITERATIONS,
                j_rel_min: 0.0,
                d_max: 0.0,
                store_iterates: false,
                ..settings
            },
        )?
        .solve(&guess)?;
        eq16.push(result.contraction_rate_to(&reference.u));
        results.push(result);
    }
    Ok(ScalarRuns { results, eq16 })
}

/// The variants of Fig. 2.
pub const ALGORITHMS: [&str; 4] = ["ilqr", "gnms", "gnms:5", "ilqr-gnms:5"];

/// One run of fig2's summary.json.
#[derive(Debug, Clone, Serialize)]
pub struct Fig2Run {
    pub algorithm: String,
    pub status: String,
    pub iterations: usize,
    pub final_cost: f64,
    pub contraction_rate: Option<f64>,
    pub contraction_rate_eq16: Option<f64>,
}

/// summary.json of Fig. 2: exact sensitivities with the merit line search (`gnms solve scalar`'s
/// defaults), and the toolbox's forward-Euler sensitivities with full steps.
#[derive(Debug, Clone, Serialize)]
pub struct Fig2Summary {
    pub experiment: &'static str,
    pub runs: Vec<Fig2Run>,
    pub euler_approx_full_step: Vec<Fig2Run>,
}

fn summarise(variants: &[Variant], runs: &ScalarRuns) -> Vec<Fig2Run> {
    variants
        .iter()
        .zip(&runs.results)
        .zip(&runs.eq16)
        .map(|((v, r), &c)| Fig2Run {
            algorithm: v.to_string(),
            status: status_name(&r.status),
            iterations: r.iterations.len() - 1,
            final_cost: r.last().cost,
            contraction_rate: r.contraction_rate(),
            contraction_rate_eq16: c,
        })
        .collect()
}

/// `gnms paper fig2`: both settings, `fig2.svg` (exact), `fig2_euler_approx.svg`, `summary.json`.
pub fn run(out: &Path) -> PaperResult<Fig2Summary> {
    let variants: Vec<Variant> = ALGORITHMS.iter().filter_map(|s| s.parse().ok()).collect();
    let base = Settings {
        j_rel_min: 1e-12,
        d_max: 1e-10,
        ..Settings::default()
    };
    let guess = scalar::initial_guess();
    let exact = solve_scalar(&variants, &base, Sensitivity::Exact)?;
    let approx = solve_scalar(
        &variants,
        &Settings {
            line_search: LineSearch::FullStep,
            ..base
        },
        Sensitivity::ForwardEulerApprox,
    )?;
    std::fs::create_dir_all(out).map_err(|e| PaperError::Io {
        path: out.display().to_string(),
        msg: e.to_string(),
    })?;
    for (file, runs) in [("fig2.svg", &exact), ("fig2_euler_approx.svg", &approx)] {
        let path = out.join(file);
        plot(&path, &variants, &runs.results, &guess).map_err(|e| PaperError::Plot {
            path: path.display().to_string(),
            msg: e.to_string(),
        })?;
    }
    let summary = Fig2Summary {
        experiment: "fig2",
        runs: summarise(&variants, &exact),
        euler_approx_full_step: summarise(&variants, &approx),
    };
    write_json(&out.join("summary.json"), &summary)?;
    Ok(summary)
}

/// Prints the table of Fig. 2.
pub fn print_table(w: &mut dyn Write, s: &Fig2Summary) -> std::io::Result<()> {
    let f = |c: Option<f64>| c.map_or("-".to_string(), |c| format!("{c:.4}"));
    for (title, runs) in [
        ("exact sensitivities, line search", &s.runs),
        (
            "forward-Euler sensitivities, full steps",
            &s.euler_approx_full_step,
        ),
    ] {
        writeln!(w, "fig2: 1-D system, {title}")?;
        writeln!(
            w,
            "{:<14} {:<22} {:>6} {:>22} {:>10} {:>10}",
            "algorithm", "status", "iters", "final cost", "C (upd.)", "C (16)"
        )?;
        for r in runs {
            writeln!(
                w,
                "{:<14} {:<22} {:>6} {:>22.15e} {:>10} {:>10}",
                r.algorithm,
                r.status,
                r.iterations,
                r.final_cost,
                f(r.contraction_rate),
                f(r.contraction_rate_eq16)
            )?;
        }
    }
    Ok(())
}

const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

/// Iterations of the reference run that eq. (16) measures against (reaches round-off on the 1-D example).
const REFERENCE_ITERATIONS: usize = 200;

/// A plotted line: label, colour, points.
type Series = (String, RGBColor, Vec<(f64, f64)>);

type PlotResult = Result<(), Box<dyn std::error::Error>>;

/// Fig. 2 of the paper: state, control and defects after the first iteration of each variant, with the
/// initial guess and the converged solution, plus the control update norms per iteration (log scale),
/// whose slope is the contraction rate.
pub fn plot(
    path: &Path,
    variants: &[Variant],
    results: &[SolveResult<1, 1>],
    guess: &InitialGuess<1, 1>,
) -> PlotResult {
    let root = SVGBackend::new(path, (1200, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((2, 2));
    let dt = scalar::DT;
    let t_end = scalar::STAGES as f64 * dt;
    let solution = &results[0];
    let first = |r: &SolveResult<1, 1>| r.iterates.get(1).or(r.iterates.last()).cloned();

    let range = |series: &[Vec<(f64, f64)>]| {
        let (lo, hi) = series.iter().flatten().fold(
            (f64::INFINITY, f64::NEG_INFINITY),
            |(lo, hi), &(_, y)| {
                if y.is_finite() {
                    (lo.min(y), hi.max(y))
                } else {
                    (lo, hi)
                }
            },
        );
        let pad = 0.05 * (hi - lo).max(1e-12);
        (lo - pad)..(hi + pad)
    };
    for (panel, (title, which)) in
        panels
            .iter()
            .zip([("state x", 0), ("control u", 1), ("defects d_n", 2)])
    {
        let mut series: Vec<Series> = Vec::new();
        for (k, (v, r)) in variants.iter().zip(results).enumerate() {
            if let Some(it) = first(r) {
                let pts: Vec<(f64, f64)> = match which {
                    0 => {
                        it.x.iter()
                            .enumerate()
                            .map(|(n, x)| (n as f64 * dt, x[0]))
                            .collect()
                    }
                    1 => {
                        it.u.iter()
                            .enumerate()
                            .map(|(n, u)| (n as f64 * dt, u[0]))
                            .collect()
                    }
                    _ => it
                        .defects
                        .iter()
                        .enumerate()
                        .map(|(n, d)| ((n + 1) as f64 * dt, d[0]))
                        .collect(),
                };
                series.push((format!("{v}, iteration 1"), COLORS[k % COLORS.len()], pts));
            }
        }
        if which < 2 {
            let init: Vec<(f64, f64)> = if which == 0 {
                guess
                    .x
                    .iter()
                    .enumerate()
                    .map(|(n, x)| (n as f64 * dt, x[0]))
                    .collect()
            } else {
                guess
                    .u
                    .iter()
                    .enumerate()
                    .map(|(n, u)| (n as f64 * dt, u[0]))
                    .collect()
            };
            let sol: Vec<(f64, f64)> = if which == 0 {
                solution
                    .x
                    .iter()
                    .enumerate()
                    .map(|(n, x)| (n as f64 * dt, x[0]))
                    .collect()
            } else {
                solution
                    .u
                    .iter()
                    .enumerate()
                    .map(|(n, u)| (n as f64 * dt, u[0]))
                    .collect()
            };
            series.push(("initial guess".into(), RGBColor(120, 120, 120), init));
            series.push(("converged solution".into(), BLACK, sol));
        }
        let pts: Vec<Vec<(f64, f64)>> = series.iter().map(|s| s.2.clone()).collect();
        let mut chart = ChartBuilder::on(panel)
            .caption(title, ("sans-serif", 20))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_end, range(&pts))?;
        chart.configure_mesh().x_desc("t [s]").draw()?;
        for (label, color, p) in series {
            let c = color;
            let finite: Vec<(f64, f64)> = p.into_iter().filter(|(_, y)| y.is_finite()).collect();
            chart
                .draw_series(LineSeries::new(finite, c.stroke_width(2)))?
                .label(label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
    }

    // Control update norms.
    let k_max = results
        .iter()
        .map(|r| r.iterations.len())
        .max()
        .unwrap_or(1) as f64;
    let du: Vec<Vec<(f64, f64)>> = results
        .iter()
        .map(|r| {
            r.iterations
                .iter()
                .filter(|i| i.du_norm > 0.0)
                .map(|i| (i.iteration as f64, i.du_norm))
                .collect()
        })
        .collect();
    let (lo, hi) = du
        .iter()
        .flatten()
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), &(_, y)| {
            (lo.min(y), hi.max(y))
        });
    let (lo, hi) = if lo.is_finite() && hi > 0.0 {
        (lo * 0.5, hi * 2.0)
    } else {
        (1e-12, 1.0)
    };
    let mut chart = ChartBuilder::on(&panels[3])
        .caption("control update |U[k] - U[k-1]|", ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..k_max, (lo..hi).log_scale())?;
    chart.configure_mesh().x_desc("iteration k").draw()?;
    for (k, (v, pts)) in variants.iter().zip(du).enumerate() {
        let c = COLORS[k % COLORS.len()];
        let rate = results[k]
            .contraction_rate()
            .map_or(String::new(), |r| format!(" (C = {r:.3})"));
        chart
            .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))?
            .label(format!("{v}{rate}"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        chart.draw_series(pts.into_iter().map(|p| Circle::new(p, 3, c.filled())))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

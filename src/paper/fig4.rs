//! Fig. 4: the HyQ trot optimisation (Sec. IV-B) with iLQR, GNMS, iLQR-GNMS(M) for three M, single
//! shooting and GNMS(M), all from the same dynamically consistent standing guess and with the same
//! termination test. Writes `fig4.svg` (cost, defect sum and control update norm per iteration),
//! `fig4_iterations.csv`, `summary.json`, and `trot.svg`, a stick-figure animation of the optimised
//! motion.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use gnms_solver::{ContinuousModel, LineSearch, Settings, SolveResult, Solver, Status, Variant};
use serde::Serialize;

use super::common::{plot_panels, progress, status_name, write_file, write_json, Line, Panel};
use super::common::{PaperError, PaperResult};
use super::trot::{self, TrotConfig, NU, NX};
use gnms_codegen::rbd::Robot;

/// The algorithms of Fig. 4, in plotting order.
pub const ALGORITHMS: [&str; 7] = [
    "ilqr",
    "gnms",
    "ilqr-gnms:25",
    "ilqr-gnms:50",
    "ilqr-gnms:100",
    "ss",
    "gnms:50",
];

/// Options of the experiment.
#[derive(Debug, Clone)]
pub struct Fig4Options {
    pub trot: TrotConfig,
    pub algorithms: Vec<Variant>,
    pub max_iterations: usize,
    /// Termination (the same for every algorithm): relative cost change and defect sum.
    pub j_rel_min: f64,
    pub d_max: f64,
    pub full_step: bool,
    pub threads: usize,
    pub out: PathBuf,
    /// Frames per second of the animation.
    pub fps: f64,
}

impl Fig4Options {
    /// The paper's setting (2.5 s, N = 2500), every algorithm of [`ALGORITHMS`].
    pub fn paper(out: PathBuf) -> Self {
        Self {
            trot: TrotConfig::default(),
            algorithms: ALGORITHMS.iter().filter_map(|s| s.parse().ok()).collect(),
            max_iterations: 100,
            j_rel_min: 1e-7,
            d_max: 1e-6,
            full_step: true,
            threads: 2,
            out,
            fps: 30.0,
        }
    }
}

/// One run of summary.json.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub algorithm: String,
    pub status: String,
    pub iterations: usize,
    pub final_cost: f64,
    pub final_defect_sum: f64,
    pub time_s: f64,
    /// Contraction rate estimated from the control updates (extra field).
    pub contraction_rate: Option<f64>,
    /// First iteration within 1 % of the common minimum (the lowest final cost of the converged runs)
    /// with total defect below 1e-2 (extra field): what the paper's "within 20 iterations" reads off a
    /// cost plot, where the termination test counts the iterations to round-off.
    pub iterations_to_1pct: Option<usize>,
}

/// summary.json of Fig. 4.
#[derive(Debug, Clone, Serialize)]
pub struct Fig4Summary {
    pub experiment: &'static str,
    pub runs: Vec<RunSummary>,
    pub stages: usize,
    pub dt: f64,
    pub substeps: usize,
    pub sensitivity: String,
    pub initial_cost: f64,
    /// Highest foot above its standing height during the animated (first converged) run, m: whether
    /// the optimised motion really lifts the feet.
    pub max_foot_lift: f64,
}

/// Settings shared by every run.
pub fn settings(opts: &Fig4Options, variant: Variant) -> Settings {
    Settings {
        variant,
        max_iterations: opts.max_iterations,
        j_rel_min: opts.j_rel_min,
        d_max: opts.d_max,
        line_search: if opts.full_step {
            LineSearch::FullStep
        } else {
            LineSearch::default()
        },
        threads: opts.threads,
        ..Settings::default()
    }
}

/// Runs the experiment on `model`; returns the summary and the runs (in the order of the options).
pub fn run<M: ContinuousModel<NX, NU> + Clone>(
    robot: &Robot,
    model: M,
    opts: &Fig4Options,
) -> PaperResult<(Fig4Summary, Vec<SolveResult<NX, NU>>)> {
    if opts.algorithms.is_empty() {
        return Err(PaperError::Option {
            name: "algorithms",
            value: String::new(),
            why: "need at least one",
        });
    }
    let t = trot::trot(robot, model, opts.trot)?;
    let bar = progress(opts.algorithms.len() as u64, "fig4 algorithms");
    let mut results = Vec::new();
    let mut runs = Vec::new();
    for &variant in &opts.algorithms {
        bar.set_message(format!("fig4 {variant}"));
        let start = Instant::now();
        let mut solver = Solver::new(t.problem.clone(), settings(opts, variant))?;
        let r = solver.solve(&t.guess)?;
        let time_s = start.elapsed().as_secs_f64();
        let last = r.last();
        runs.push(RunSummary {
            algorithm: variant.to_string(),
            status: status_name(&r.status),
            iterations: r.iterations.len() - 1,
            final_cost: last.cost,
            final_defect_sum: last.defect_sum,
            time_s,
            contraction_rate: r.contraction_rate(),
            iterations_to_1pct: None,
        });
        results.push(r);
        bar.inc(1);
    }
    bar.finish_and_clear();
    mark_near_minimum(&mut runs, &results);
    let summary = Fig4Summary {
        experiment: "fig4",
        runs,
        stages: t.problem.stages,
        dt: opts.trot.dt,
        substeps: opts.trot.substeps,
        sensitivity: format!("{:?}", opts.trot.sensitivity),
        initial_cost: results[0].iterations[0].cost,
        max_foot_lift: foot_lift(robot, animated(&results))?,
    };
    write_outputs(robot, opts, &summary, &results)?;
    Ok((summary, results))
}

/// Fills `iterations_to_1pct` of every run against the lowest final cost of the converged runs.
fn mark_near_minimum(runs: &mut [RunSummary], results: &[SolveResult<NX, NU>]) {
    let minimum = results
        .iter()
        .filter(|r| r.status == Status::Converged)
        .map(|r| r.last().cost)
        .fold(f64::INFINITY, f64::min);
    if !minimum.is_finite() {
        return;
    }
    for (run, r) in runs.iter_mut().zip(results) {
        run.iterations_to_1pct = r
            .iterations
            .iter()
            .position(|i| (i.cost - minimum).abs() <= 1e-2 * minimum.abs() && i.defect_sum < 1e-2);
    }
}

fn write_outputs(
    robot: &Robot,
    opts: &Fig4Options,
    summary: &Fig4Summary,
    results: &[SolveResult<NX, NU>],
) -> PaperResult<()> {
    let dir = &opts.out;
    write_json(&dir.join("summary.json"), summary)?;
    let mut csv = String::from("algorithm,iteration,cost,defect_sum,du_norm,step,time_ms\n");
    for (v, r) in opts.algorithms.iter().zip(results) {
        for i in &r.iterations {
            csv += &format!(
                "{v},{},{:e},{:e},{:e},{},{}\n",
                i.iteration, i.cost, i.defect_sum, i.du_norm, i.step, i.time_ms
            );
        }
    }
    write_file(&dir.join("fig4_iterations.csv"), &csv)?;
    let line = |f: &dyn Fn(&gnms_solver::IterationRecord) -> f64, skip0: bool| -> Vec<Line> {
        opts.algorithms
            .iter()
            .zip(results)
            .map(|(v, r)| Line {
                label: v.to_string(),
                points: r
                    .iterations
                    .iter()
                    .filter(|i| !skip0 || i.iteration > 0)
                    .map(|i| (i.iteration as f64, f(i)))
                    .collect(),
                bars: Vec::new(),
                dashed: false,
            })
            .collect()
    };
    let panels = [
        Panel {
            title: "cost J".into(),
            x_label: "iteration".into(),
            y_label: "J".into(),
            log_y: true,
            lines: line(&|i| i.cost, false),
        },
        Panel {
            title: "total defect sum |d|_1".into(),
            x_label: "iteration".into(),
            y_label: "defects".into(),
            log_y: true,
            lines: line(&|i| i.defect_sum, true),
        },
        Panel {
            title: "control update |U[k] - U[k-1]|".into(),
            x_label: "iteration".into(),
            y_label: "|dU|".into(),
            log_y: true,
            lines: line(&|i| i.du_norm, true),
        },
    ];
    plot_panels(&dir.join("fig4.svg"), &panels, (1500, 500))?;
    // The animation shows the first converged run (else the first run).
    animation(
        robot,
        &animated(results).x,
        opts.trot.dt,
        opts.fps,
        &dir.join("trot.svg"),
    )?;
    Ok(())
}

/// The run shown in the animation: the first converged one, else the first.
fn animated(results: &[SolveResult<NX, NU>]) -> &SolveResult<NX, NU> {
    results
        .iter()
        .find(|r| r.converged())
        .unwrap_or(&results[0])
}

/// The largest rise of any foot above its height at t = 0 along the states of `r`.
fn foot_lift(robot: &Robot, r: &SolveResult<NX, NU>) -> PaperResult<f64> {
    let start = trot::foot_positions(robot, &r.x[0]).map_err(|e| PaperError::Trot(e.into()))?;
    let mut lift = 0.0f64;
    for x in r.x.iter().step_by(5) {
        let feet = trot::foot_positions(robot, x).map_err(|e| PaperError::Trot(e.into()))?;
        for (f, s) in feet.iter().zip(&start) {
            lift = lift.max(f[2] - s[2]);
        }
    }
    Ok(lift)
}

/// Prints the table of the runs.
pub fn print_table(w: &mut dyn Write, s: &Fig4Summary) -> std::io::Result<()> {
    writeln!(
        w,
        "fig4: HyQ trot, N = {}, dt = {} s, RK4 x{}, {} sensitivities; initial cost {:.6e}; \
         highest foot lift {:.3} m",
        s.stages, s.dt, s.substeps, s.sensitivity, s.initial_cost, s.max_foot_lift
    )?;
    writeln!(
        w,
        "{:<15} {:<34} {:>6} {:>6} {:>14} {:>11} {:>7} {:>9}",
        "algorithm", "status", "iters", "to 1%", "final cost", "defects", "C", "time s"
    )?;
    for r in &s.runs {
        writeln!(
            w,
            "{:<15} {:<34} {:>6} {:>6} {:>14.8e} {:>11.3e} {:>7} {:>9.2}",
            r.algorithm,
            r.status,
            r.iterations,
            r.iterations_to_1pct.map_or("-".into(), |k| k.to_string()),
            r.final_cost,
            r.final_defect_sum,
            r.contraction_rate.map_or("-".into(), |c| format!("{c:.3}")),
            r.time_s
        )?;
    }
    Ok(())
}

/// Frames drawn for the stick figure: per leg haa, hfe, kfe joints and the foot.
const LEG_FRAMES: [[&str; 4]; 4] = [
    ["lf_haa_joint", "lf_hfe_joint", "lf_kfe_joint", "lf_foot"],
    ["rf_haa_joint", "rf_hfe_joint", "rf_kfe_joint", "rf_foot"],
    ["lh_haa_joint", "lh_hfe_joint", "lh_kfe_joint", "lh_foot"],
    ["rh_haa_joint", "rh_hfe_joint", "rh_kfe_joint", "rh_foot"],
];

/// A self-contained SVG with SMIL animation of the trunk (the polygon through the four hips) and legs,
/// side view (x, z) left and front view (y, z) right, from forward kinematics of the states `x` sampled
/// at `fps`. Opens in any browser.
pub fn animation(
    robot: &Robot,
    x: &[nalgebra::SVector<f64, NX>],
    dt: f64,
    fps: f64,
    path: &Path,
) -> PaperResult<()> {
    let n = x.len();
    let duration = (n.saturating_sub(1)) as f64 * dt;
    let frames = ((duration * fps).round() as usize).max(1);
    let names: Vec<&str> = LEG_FRAMES.iter().flatten().copied().collect();
    let mut pts = Vec::with_capacity(frames + 1);
    for f in 0..=frames {
        let k = ((f as f64 / fps) / dt).round() as usize;
        let p = trot::frame_positions(robot, &x[k.min(n - 1)], &names)
            .map_err(|e| PaperError::Trot(e.into()))?;
        pts.push(p);
    }
    // Scale: metres to pixels, both views 400 px wide.
    let s = 300.0;
    let ground = 420.0;
    let side = |p: &[f64; 3]| (200.0 + s * (p[0] - x[0][3]), ground - s * p[2]);
    let front = |p: &[f64; 3]| (650.0 - s * (p[1] - x[0][4]), ground - s * p[2]);
    let poly = |frame: &[[f64; 3]], idx: &[usize], view: &dyn Fn(&[f64; 3]) -> (f64, f64)| {
        idx.iter()
            .map(|&i| {
                let (a, b) = view(&frame[i]);
                format!("{a:.1},{b:.1}")
            })
            .collect::<Vec<_>>()
            .join(" ")
    };
    let total = frames as f64 / fps;
    let mut svg = String::new();
    svg += "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"900\" height=\"480\" viewBox=\"0 0 900 480\">\n";
    svg += "<rect width=\"900\" height=\"480\" fill=\"white\"/>\n";
    svg += &format!("<line x1=\"0\" y1=\"{ground}\" x2=\"900\" y2=\"{ground}\" stroke=\"#555\" stroke-width=\"2\"/>\n");
    svg += "<text x=\"20\" y=\"30\" font-family=\"sans-serif\" font-size=\"16\">HyQ trot, side view (x, z)</text>\n";
    svg += "<text x=\"470\" y=\"30\" font-family=\"sans-serif\" font-size=\"16\">front view (y, z)</text>\n";
    let colors = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd"];
    for view in [&side as &dyn Fn(&[f64; 3]) -> (f64, f64), &front] {
        // Trunk: hips LF, RF, RH, LH.
        let trunk: Vec<String> = pts
            .iter()
            .map(|f| poly(f, &[0, 4, 12, 8, 0], view))
            .collect();
        svg += &animated_polyline(&trunk, "#333", 5.0, total);
        for (leg, color) in colors.iter().enumerate() {
            let idx: Vec<usize> = (0..4).map(|j| 4 * leg + j).collect();
            let legs: Vec<String> = pts.iter().map(|f| poly(f, &idx, view)).collect();
            svg += &animated_polyline(&legs, color, 3.0, total);
        }
    }
    svg += "<text x=\"20\" y=\"465\" font-family=\"sans-serif\" font-size=\"13\">legs: LF blue, RF red, LH green, RH purple</text>\n";
    svg += "</svg>\n";
    write_file(path, &svg)
}

fn animated_polyline(frames: &[String], color: &str, width: f64, dur: f64) -> String {
    let first = frames.first().cloned().unwrap_or_default();
    format!(
        "<polyline points=\"{first}\" fill=\"none\" stroke=\"{color}\" stroke-width=\"{width}\" stroke-linejoin=\"round\">\
<animate attributeName=\"points\" dur=\"{dur:.3}s\" repeatCount=\"indefinite\" calcMode=\"discrete\" values=\"{}\"/></polyline>\n",
        frames.join(";")
    )
}

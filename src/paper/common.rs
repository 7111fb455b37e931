//! Shared pieces of the experiments: errors, status names, seeded noise, per-iteration plots, JSON and
//! progress bars.

use gnms_solver::{SolverError, Status};
use plotters::prelude::*;
use std::path::Path;

use super::trot::TrotError;

/// What can end an experiment.
#[derive(Debug, thiserror::Error)]
pub enum PaperError {
    #[error(transparent)]
    Trot(#[from] TrotError),
    #[error("solver: {0}")]
    Solver(#[from] SolverError),
    #[error("cannot write {path}: {msg}")]
    Io { path: String, msg: String },
    #[error("plot {path}: {msg}")]
    Plot { path: String, msg: String },
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("bad option {name} = {value}: {why}")]
    Option {
        name: &'static str,
        value: String,
        why: &'static str,
    },
}

/// A `Result` of an experiment.
pub type PaperResult<T> = Result<T, PaperError>;

/// Writes `text` to `path`, creating its directory.
pub fn write_file(path: &Path, text: &str) -> PaperResult<()> {
    let io = |e: std::io::Error| PaperError::Io {
        path: path.display().to_string(),
        msg: e.to_string(),
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    std::fs::write(path, text).map_err(io)
}

/// Pretty JSON with a final newline.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> PaperResult<()> {
    write_file(path, &(serde_json::to_string_pretty(value)? + "\n"))
}

/// The status names of summary.json.
pub fn status_name(s: &Status) -> String {
    match s {
        Status::Converged => "converged".into(),
        Status::MaxIterations => "max_iterations".into(),
        Status::Diverged { iteration, stage } => {
            format!("diverged (iteration {iteration}, stage {stage})")
        }
        Status::LineSearchFailed { iteration } => {
            format!("line_search_failed (iteration {iteration})")
        }
    }
}

/// Seeded standard normal samples (SplitMix64 and Box-Muller): results reproducible from a seed with
/// no dependency, one independent stream per sample index.
pub struct Normal {
    state: u64,
}

impl Normal {
    /// The stream of sample `index` under `seed`.
    pub fn new(seed: u64, index: u64) -> Self {
        let mut n = Self {
            state: seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        };
        n.next_u64();
        n
    }

    fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in (0, 1].
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }

    /// A standard normal sample.
    pub fn sample(&mut self) -> f64 {
        let (a, b) = (self.uniform(), self.uniform());
        (-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos()
    }
}

/// Line colours of the plots.
pub const COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
    RGBColor(140, 86, 75),
    RGBColor(127, 127, 127),
];

/// One line of a per-iteration plot: label and (x, y) points; error bars optional.
pub struct Line {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    /// (x, low, high) error bars.
    pub bars: Vec<(f64, f64, f64)>,
    pub dashed: bool,
}

/// A panel: title, axis labels, log scale on y, lines.
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub log_y: bool,
    pub lines: Vec<Line>,
}

fn plot_err(path: &Path, e: impl std::fmt::Display) -> PaperError {
    PaperError::Plot {
        path: path.display().to_string(),
        msg: e.to_string(),
    }
}

/// Draws `panels` side by side (one row) into an SVG at `path`. Non-finite points and, on a log axis,
/// non-positive ones are left out.
pub fn plot_panels(path: &Path, panels: &[Panel], size: (u32, u32)) -> PaperResult<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| plot_err(path, e))?;
    }
    let root = SVGBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let areas = root.split_evenly((1, panels.len().max(1)));
    for (area, panel) in areas.iter().zip(panels) {
        draw_panel(area, panel).map_err(|e| plot_err(path, e))?;
    }
    root.present().map_err(|e| plot_err(path, e))?;
    Ok(())
}

type DrawResult = Result<(), Box<dyn std::error::Error>>;

fn draw_panel(area: &DrawingArea<SVGBackend, plotters::coord::Shift>, p: &Panel) -> DrawResult {
    let keep = |&(x, y): &(f64, f64)| x.is_finite() && y.is_finite() && (!p.log_y || y > 0.0);
    let pts: Vec<(f64, f64)> = p
        .lines
        .iter()
        .flat_map(|l| {
            l.points.iter().copied().chain(
                l.bars
                    .iter()
                    .flat_map(|&(x, lo, hi)| [(x, lo), (x, hi)].into_iter()),
            )
        })
        .filter(keep)
        .collect();
    let (x0, x1) = pts
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &(x, _)| {
            (a.min(x), b.max(x))
        });
    let (y0, y1) = pts
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &(_, y)| {
            (a.min(y), b.max(y))
        });
    let (x0, x1) = if x0.is_finite() && x1 > x0 {
        (x0, x1)
    } else {
        (0.0, 1.0)
    };
    let mut chart = ChartBuilder::on(area);
    chart
        .caption(&p.title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(70);
    if p.log_y {
        let (lo, hi) = if y0.is_finite() && y1 >= y0 {
            (y0 * 0.5, y1 * 2.0)
        } else {
            (1e-12, 1.0)
        };
        let mut c = chart.build_cartesian_2d(x0..x1, (lo..hi).log_scale())?;
        c.configure_mesh()
            .x_desc(p.x_label.as_str())
            .y_desc(p.y_label.as_str())
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .draw()?;
        draw_lines(&mut c, p, &keep)?;
    } else {
        let (lo, hi) = if y0.is_finite() && y1 > y0 {
            let pad = 0.05 * (y1 - y0);
            (y0 - pad, y1 + pad)
        } else {
            (y0 - 1.0, y0 + 1.0)
        };
        let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) };
        let mut c = chart.build_cartesian_2d(x0..x1, lo..hi)?;
        c.configure_mesh()
            .x_desc(p.x_label.as_str())
            .y_desc(p.y_label.as_str())
            .draw()?;
        draw_lines(&mut c, p, &keep)?;
    }
    Ok(())
}

fn draw_lines<'a, X, Y>(
    c: &mut ChartContext<'a, SVGBackend<'a>, Cartesian2d<X, Y>>,
    p: &Panel,
    keep: &dyn Fn(&(f64, f64)) -> bool,
) -> DrawResult
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    for (k, l) in p.lines.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        let pts: Vec<(f64, f64)> = l.points.iter().copied().filter(keep).collect();
        let style = color.stroke_width(2);
        if l.dashed {
            c.draw_series(DashedLineSeries::new(pts.clone(), 6, 4, style))?
                .label(l.label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        } else {
            c.draw_series(LineSeries::new(pts.clone(), style))?
                .label(l.label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
            c.draw_series(pts.iter().map(|&q| Circle::new(q, 2, color.filled())))?;
        }
        for &(x, lo, hi) in &l.bars {
            if keep(&(x, lo)) && keep(&(x, hi)) {
                c.draw_series(std::iter::once(PathElement::new(
                    vec![(x, lo), (x, hi)],
                    color.stroke_width(1),
                )))?;
            }
        }
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

/// A progress bar on stderr (hidden when stderr is not a terminal, as indicatif does).
pub fn progress(len: u64, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{msg:>24} [{elapsed_precise}] {wide_bar} {pos}/{len} (eta {eta})",
    ) {
        bar.set_style(style);
    }
    bar.set_message(what.to_string());
    bar
}

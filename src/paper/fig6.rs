//! Fig. 6: the asymptotic contraction rate as a function of the number of shooting intervals M for
//! GNMS(M) and iLQR-GNMS(M), on the tracking problem of [`super::fig5`] (same window, perturbations,
//! full steps and rate estimate), with both sensitivity settings. A rate is `null` where the variant is
//! unstable (diverged or not at round-off after the iteration limit in at least half the samples).

use std::io::Write;

use gnms_solver::{ContinuousModel, Sensitivity, Variant};
use serde::Serialize;

use super::common::{plot_panels, write_json, Line, Panel, PaperResult};
use super::fig5::{self, Reference, Stat, TrackingOptions};
use super::trot::{NU, NX};
use gnms_codegen::rbd::Robot;

/// The values of M (those above the window length are dropped; M = N is GNMS, M = 1 is single
/// shooting / iLQR).
pub const INTERVALS: [usize; 10] = [1, 2, 5, 10, 20, 25, 50, 100, 200, 400];

/// One row of summary.json.
#[derive(Debug, Clone, Serialize)]
#[allow(non_snake_case)]
pub struct RateRow {
    pub M: usize,
    pub gnms_m: Option<f64>,
    pub ilqr_gnms_m: Option<f64>,
    /// The same with standard deviations, and the forward-Euler sensitivity setting (extra fields).
    pub gnms_m_stat: Option<Stat>,
    pub ilqr_gnms_m_stat: Option<Stat>,
    pub euler_approx_gnms_m: Option<f64>,
    pub euler_approx_ilqr_gnms_m: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Fig6Summary {
    pub experiment: &'static str,
    pub rates: Vec<RateRow>,
    pub samples: usize,
    pub seed: u64,
    pub stages: usize,
    pub dt: f64,
}

/// Runs Fig. 6; `reference` is the optimised trot (optimised here when `None`).
pub fn run<M: ContinuousModel<NX, NU> + Clone + Send>(
    robot: &Robot,
    model: M,
    opts: &TrackingOptions,
    reference: Option<&Reference>,
) -> PaperResult<Fig6Summary> {
    let own;
    let reference = match reference {
        Some(r) => r,
        None => {
            own = fig5::optimise_trot(robot, model.clone(), opts.trot)?;
            &own
        }
    };
    let ms: Vec<usize> = INTERVALS
        .iter()
        .copied()
        .filter(|&m| m <= opts.stages)
        .collect();
    let variants: Vec<Variant> = ms
        .iter()
        .flat_map(|&m| [Variant::gnms_m(m), Variant::ilqr_gnms(m)])
        .collect();
    let mut stats = Vec::new();
    for (sens, tag) in [
        (Sensitivity::Exact, "exact"),
        (Sensitivity::ForwardEulerApprox, "euler_approx"),
    ] {
        let (p, g) =
            fig5::tracking_problem(model.clone(), reference, opts.trot, opts.stages, sens)?;
        stats.push(fig5::sample_rates(
            &p,
            &g,
            &variants,
            opts,
            &format!("fig6 {tag}"),
        )?);
    }
    let rate = |s: usize, k: usize| stats[s][k].rate;
    let rows: Vec<RateRow> = ms
        .iter()
        .enumerate()
        .map(|(i, &m)| RateRow {
            M: m,
            gnms_m: rate(0, 2 * i).map(|s| s.mean),
            ilqr_gnms_m: rate(0, 2 * i + 1).map(|s| s.mean),
            gnms_m_stat: rate(0, 2 * i),
            ilqr_gnms_m_stat: rate(0, 2 * i + 1),
            euler_approx_gnms_m: rate(1, 2 * i).map(|s| s.mean),
            euler_approx_ilqr_gnms_m: rate(1, 2 * i + 1).map(|s| s.mean),
        })
        .collect();
    let summary = Fig6Summary {
        experiment: "fig6",
        rates: rows,
        samples: opts.samples,
        seed: opts.seed,
        stages: opts.stages,
        dt: opts.trot.dt,
    };
    let series = |f: &dyn Fn(&RateRow) -> Option<f64>, label: &str, dashed: bool| Line {
        label: label.into(),
        points: summary
            .rates
            .iter()
            .filter_map(|r| f(r).map(|c| (r.M as f64, c)))
            .collect(),
        bars: Vec::new(),
        dashed,
    };
    plot_panels(
        &opts.out.join("fig6.svg"),
        &[Panel {
            title: "contraction rate C vs M (missing points: unstable)".into(),
            x_label: "M (log axis not used: values 1..N)".into(),
            y_label: "C".into(),
            log_y: false,
            lines: vec![
                series(&|r| r.gnms_m, "GNMS(M), exact", false),
                series(&|r| r.ilqr_gnms_m, "iLQR-GNMS(M), exact", false),
                series(
                    &|r| r.euler_approx_gnms_m,
                    "GNMS(M), forward-Euler A, B",
                    true,
                ),
                series(
                    &|r| r.euler_approx_ilqr_gnms_m,
                    "iLQR-GNMS(M), forward-Euler A, B",
                    true,
                ),
            ],
        }],
        (900, 600),
    )?;
    write_json(&opts.out.join("summary.json"), &summary)?;
    Ok(summary)
}

/// Prints the table of Fig. 6.
pub fn print_table(w: &mut dyn Write, s: &Fig6Summary) -> std::io::Result<()> {
    let f = |c: Option<f64>| c.map_or("unstable".to_string(), |c| format!("{c:.4}"));
    writeln!(
        w,
        "fig6: contraction rate vs M, N = {}, dt = {} s, {} samples",
        s.stages, s.dt, s.samples
    )?;
    writeln!(
        w,
        "{:>5} {:>12} {:>14} | {:>16} {:>18}",
        "M", "GNMS(M)", "iLQR-GNMS(M)", "GNMS(M) euler", "iLQR-GNMS(M) euler"
    )?;
    for r in &s.rates {
        writeln!(
            w,
            "{:>5} {:>12} {:>14} | {:>16} {:>18}",
            r.M,
            f(r.gnms_m),
            f(r.ilqr_gnms_m),
            f(r.euler_approx_gnms_m),
            f(r.euler_approx_ilqr_gnms_m)
        )?;
    }
    Ok(())
}

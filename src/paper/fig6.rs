//! Fig. 6: the asymptotic contraction rate as a function of the number of shooting intervals M for
//! GNMS(M) and iLQR-GNMS(M), on the tracking problem of [`super::fig5`] (same window, perturbations,
//! full steps and rate estimate), with every sensitivity setting of [`fig5::SETTINGS`]. A rate is
//! `null` where the variant is unstable (diverged or not settled after the iteration limit in at
//! least half the samples).

use std::io::Write;

use gnms_solver::{ContinuousModel, Variant};
use serde::Serialize;

use super::common::{plot_panels, write_json, Line, Panel, PaperResult};
use super::fig5::{self, AlgorithmStats, Reference, Stat, TrackingOptions};
use super::trot::{NU, NX};
use gnms_codegen::rbd::Robot;

/// The values of M (those above the window length are dropped; M = N is GNMS, M = 1 is single
/// shooting / iLQR).
pub const INTERVALS: [usize; 10] = [1, 2, 5, 10, 20, 25, 50, 100, 200, 400];

/// GNMS(M) and iLQR-GNMS(M) at one M under one sensitivity setting.
#[derive(Debug, Clone, Serialize)]
pub struct SettingRow {
    pub gnms_m: Option<Stat>,
    pub ilqr_gnms_m: Option<Stat>,
    pub gnms_m_unstable: usize,
    pub ilqr_gnms_m_unstable: usize,
}

impl SettingRow {
    fn new(gnms_m: &AlgorithmStats, ilqr_gnms_m: &AlgorithmStats) -> Self {
        Self {
            gnms_m: gnms_m.rate,
            ilqr_gnms_m: ilqr_gnms_m.rate,
            gnms_m_unstable: gnms_m.unstable_samples,
            ilqr_gnms_m_unstable: ilqr_gnms_m.unstable_samples,
        }
    }
}

/// One row of summary.json: the issue's `M`, `gnms_m`, `ilqr_gnms_m` (mean rates, exact
/// sensitivities), then every setting with standard deviations and unstable counts (extra fields).
#[derive(Debug, Clone, Serialize)]
#[allow(non_snake_case)]
pub struct RateRow {
    pub M: usize,
    pub gnms_m: Option<f64>,
    pub ilqr_gnms_m: Option<f64>,
    pub exact: SettingRow,
    pub euler_approx: SettingRow,
    pub backward_euler: SettingRow,
}

#[derive(Debug, Clone, Serialize)]
pub struct Fig6Summary {
    pub experiment: &'static str,
    pub rates: Vec<RateRow>,
    pub samples: usize,
    pub seed: u64,
    pub stages: usize,
    pub dt: f64,
    pub threads: usize,
    /// Wall time of each setting's samples: exact, euler_approx, backward_euler.
    pub seconds: [f64; 3],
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
    let mut runs = Vec::new();
    for (sens, tag) in fig5::SETTINGS {
        let (p, g) =
            fig5::tracking_problem(model.clone(), reference, opts.trot, opts.stages, sens)?;
        runs.push(fig5::sample_rates(
            &p,
            &g,
            &variants,
            opts,
            &format!("fig6 {tag}"),
        )?);
    }
    let row =
        |s: usize, i: usize| SettingRow::new(&runs[s].stats[2 * i], &runs[s].stats[2 * i + 1]);
    let rows: Vec<RateRow> = ms
        .iter()
        .enumerate()
        .map(|(i, &m)| {
            let exact = row(0, i);
            RateRow {
                M: m,
                gnms_m: exact.gnms_m.map(|s| s.mean),
                ilqr_gnms_m: exact.ilqr_gnms_m.map(|s| s.mean),
                exact,
                euler_approx: row(1, i),
                backward_euler: row(2, i),
            }
        })
        .collect();
    let summary = Fig6Summary {
        experiment: "fig6",
        rates: rows,
        samples: opts.samples,
        seed: opts.seed,
        stages: opts.stages,
        dt: opts.trot.dt,
        threads: opts.threads,
        seconds: [runs[0].seconds, runs[1].seconds, runs[2].seconds],
    };
    let series = |f: &dyn Fn(&RateRow) -> Option<Stat>, label: &str, dashed: bool| Line {
        label: label.into(),
        points: summary
            .rates
            .iter()
            .filter_map(|r| f(r).map(|c| (r.M as f64, c.mean)))
            .collect(),
        bars: Vec::new(),
        dashed,
    };
    plot_panels(
        &opts.out.join("fig6.svg"),
        &[Panel {
            title: "contraction rate C vs M (missing points: unstable)".into(),
            x_label: "M (linear axis, values 1..N)".into(),
            y_label: "C".into(),
            log_y: false,
            lines: vec![
                series(&|r| r.exact.gnms_m, "GNMS(M), exact", false),
                series(&|r| r.exact.ilqr_gnms_m, "iLQR-GNMS(M), exact", false),
                series(&|r| r.euler_approx.gnms_m, "GNMS(M), forward Euler", true),
                series(
                    &|r| r.euler_approx.ilqr_gnms_m,
                    "iLQR-GNMS(M), forward Euler",
                    true,
                ),
                series(
                    &|r| r.backward_euler.gnms_m,
                    "GNMS(M), backward Euler",
                    true,
                ),
                series(
                    &|r| r.backward_euler.ilqr_gnms_m,
                    "iLQR-GNMS(M), backward Euler",
                    true,
                ),
            ],
        }],
        (900, 600),
    )?;
    write_json(&opts.out.join("summary.json"), &summary)?;
    Ok(summary)
}

/// Prints the table of Fig. 6: mean rates per setting, with the unstable count in brackets where
/// any sample was unstable.
pub fn print_table(w: &mut dyn Write, s: &Fig6Summary) -> std::io::Result<()> {
    let f = |c: Option<Stat>, unstable: usize| {
        let c = c.map_or("unstable".to_string(), |c| format!("{:.4}", c.mean));
        if unstable > 0 {
            format!("{c} ({unstable})")
        } else {
            c
        }
    };
    writeln!(
        w,
        "fig6: contraction rate vs M, N = {}, dt = {} s, {} samples; (n): unstable samples; wall {:.1}/{:.1}/{:.1} s",
        s.stages, s.dt, s.samples, s.seconds[0], s.seconds[1], s.seconds[2]
    )?;
    writeln!(
        w,
        "{:>5} | {:>14} {:>14} | {:>14} {:>14} | {:>14} {:>14}",
        "M",
        "GNMS(M)",
        "iLQR-GNMS(M)",
        "GNMS(M) fwd",
        "iLQR-GNMS fwd",
        "GNMS(M) bwd",
        "iLQR-GNMS bwd"
    )?;
    writeln!(
        w,
        "{:>5} | {:>29} | {:>29} | {:>29}",
        "", "exact", "euler_approx", "backward_euler"
    )?;
    for r in &s.rates {
        writeln!(
            w,
            "{:>5} | {:>14} {:>14} | {:>14} {:>14} | {:>14} {:>14}",
            r.M,
            f(r.exact.gnms_m, r.exact.gnms_m_unstable),
            f(r.exact.ilqr_gnms_m, r.exact.ilqr_gnms_m_unstable),
            f(r.euler_approx.gnms_m, r.euler_approx.gnms_m_unstable),
            f(
                r.euler_approx.ilqr_gnms_m,
                r.euler_approx.ilqr_gnms_m_unstable
            ),
            f(r.backward_euler.gnms_m, r.backward_euler.gnms_m_unstable),
            f(
                r.backward_euler.ilqr_gnms_m,
                r.backward_euler.ilqr_gnms_m_unstable
            ),
        )?;
    }
    Ok(())
}

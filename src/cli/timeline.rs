//! `gnms bench --repeat MODE --timeline PATH`: what each solver thread did in an iteration, as an
//! SVG Gantt chart (one panel per iteration shown, one row per thread, each span labelled with its
//! stages where the label fits). The critical path of a prepared iteration is visible at a
//! glance: the forward sweep, the rollout that the sweep waits for, then the serial sweep chasing
//! the rollouts.

use gnms::solver::{Span, SpanKind};
use plotters::prelude::*;
use std::path::Path;

/// One panel: a title and an iteration's spans.
pub struct Panel<'a> {
    pub title: String,
    pub spans: &'a [Span],
}

const WIDTH: u32 = 1100;
const PANEL_HEIGHT: u32 = 190;

fn colour(kind: SpanKind) -> RGBColor {
    match kind {
        SpanKind::Forward => RGBColor(150, 150, 150),
        SpanKind::Linearise => RGBColor(60, 160, 90),
        SpanKind::Rollout => RGBColor(70, 120, 190),
        SpanKind::Sweep => RGBColor(230, 140, 40),
    }
}

fn label(s: &Span) -> String {
    match (s.kind, s.first == s.last) {
        (SpanKind::Forward, _) => "forward".into(),
        (_, true) => s.first.to_string(),
        (_, false) => format!("{}-{}", s.first, s.last),
    }
}

/// Writes the panels to `path` (SVG), on one time axis in microseconds.
pub fn write_svg(path: &Path, panels: &[Panel<'_>]) -> Result<(), Box<dyn std::error::Error>> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let end = panels
        .iter()
        .flat_map(|p| p.spans.iter().map(|s| s.end_us))
        .fold(1.0_f64, f64::max);
    // One row per thread that did anything, in the order of their numbers.
    let mut rows: Vec<usize> = panels
        .iter()
        .flat_map(|p| p.spans.iter().map(|s| s.thread))
        .collect();
    rows.sort_unstable();
    rows.dedup();
    let row_of = |thread: usize| rows.iter().position(|&t| t == thread).unwrap_or(0) as f64;
    let name = |row: usize| match rows.get(row) {
        Some(0) => "caller".to_string(),
        Some(t) => format!("pool thread {}", t - 1),
        None => String::new(),
    };
    let threads = rows.len().max(1);
    let height = PANEL_HEIGHT * panels.len().max(1) as u32;
    let root = SVGBackend::new(path, (WIDTH, height)).into_drawing_area();
    root.fill(&WHITE)?;
    for (area, panel) in root
        .split_evenly((panels.len().max(1), 1))
        .iter()
        .zip(panels)
    {
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, ("sans-serif", 14))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(95)
            .build_cartesian_2d(0.0..end * 1.02, 0.0..threads as f64)?;
        chart
            .configure_mesh()
            .disable_y_mesh()
            .x_desc("microseconds since the iteration began")
            // Labels at the rows' middles (0.5, 1.5, ...), none at their edges.
            .y_labels(2 * threads + 1)
            .y_label_formatter(&|y| match y.fract() == 0.5 {
                true => name(y.floor() as usize),
                false => String::new(),
            })
            .x_label_formatter(&|x| format!("{x:.0}"))
            .draw()?;
        for s in panel.spans {
            let row = row_of(s.thread);
            let style = colour(s.kind).filled();
            chart.draw_series(std::iter::once(Rectangle::new(
                [(s.start_us, row + 0.15), (s.end_us, row + 0.85)],
                style,
            )))?;
            chart.draw_series(std::iter::once(Rectangle::new(
                [(s.start_us, row + 0.15), (s.end_us, row + 0.85)],
                WHITE.stroke_width(1),
            )))?;
            // A label where it fits (about 6 px per character at this size, on this axis).
            let text = label(s);
            let px = (s.end_us - s.start_us) / (end * 1.02) * f64::from(WIDTH - 90);
            if px > 6.5 * text.len() as f64 {
                let mid = 0.5 * (s.start_us + s.end_us);
                chart.draw_series(std::iter::once(Text::new(
                    text,
                    (mid, row + 0.62),
                    ("sans-serif", 11).into_font().color(&WHITE).pos(
                        plotters::style::text_anchor::Pos::new(
                            plotters::style::text_anchor::HPos::Center,
                            plotters::style::text_anchor::VPos::Center,
                        ),
                    ),
                )))?;
            }
        }
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn span(thread: usize, kind: SpanKind, first: usize, last: usize, t: (f64, f64)) -> Span {
        Span {
            thread,
            kind,
            first,
            last,
            start_us: t.0,
            end_us: t.1,
        }
    }

    #[test]
    fn the_svg_has_a_row_per_working_thread_and_labels_where_they_fit() {
        let spans = [
            span(1, SpanKind::Forward, 0, 124, (5.0, 80.0)),
            span(2, SpanKind::Rollout, 105, 124, (80.0, 250.0)),
            span(1, SpanKind::Sweep, 120, 124, (250.0, 251.0)),
        ];
        let path = std::env::temp_dir().join(format!("gnms-timeline-{}.svg", std::process::id()));
        let panels = [Panel {
            title: "test".into(),
            spans: &spans,
        }];
        write_svg(&path, &panels).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        // The backend writes each text on a line of its own.
        let has = |text: &str| svg.lines().any(|l| l.trim() == text);
        assert!(has("forward") && has("105-124"));
        // One microsecond is too narrow for its label.
        assert!(!has("120-124"));
        // Threads 1 and 2 (the pool's 0 and 1) have rows, the idle caller has none.
        assert!(svg.contains("pool thread 0") && svg.contains("pool thread 1"));
        assert!(!svg.contains("caller"));
    }
}

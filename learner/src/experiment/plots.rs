//! The report's PNG figures (plotters' bitmap backend, as the run directory's learning curve).

use super::report::{Band, Stats};
use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

/// One bar of a collision figure.
#[derive(Debug, Clone)]
pub struct Bar {
    pub label: String,
    pub stats: Stats,
}

fn color(i: usize) -> RGBColor {
    const COLORS: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
    ];
    COLORS[i % COLORS.len()]
}

/// Draws into a temporary file next to `path` and renames it, so a reader never sees half a PNG.
pub(crate) fn draw_atomic(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .context("figure path has no file name")?;
    // The bitmap backend picks the encoder from the extension: keep `.png` last.
    let tmp = path.with_file_name(format!(".{name}.tmp.png"));
    {
        let root = BitMapBackend::new(&tmp, size).into_drawing_area();
        root.fill(&WHITE)?;
        draw(&root)?;
        root.present()?;
    }
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))
}

/// Success rate against training steps: one mean line and min-max band per series, and the
/// convergence threshold.
pub fn success_curves(path: &Path, title: &str, series: &[(String, Band)]) -> anyhow::Result<()> {
    draw_atomic(path, (900, 560), |root| {
        let max_step = series
            .iter()
            .filter_map(|(_, b)| b.steps.last().copied())
            .fold(1.0f64, f64::max);
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..max_step, 0.0..1.02)?;
        let thousands = max_step >= 10_000.0;
        chart
            .configure_mesh()
            .x_label_formatter(&|x| {
                if thousands {
                    format!("{:.0}k", x / 1000.0)
                } else {
                    format!("{x:.0}")
                }
            })
            .x_desc("training steps")
            .y_desc("success rate (last 20 episodes)")
            .draw()?;
        chart.draw_series(DashedLineSeries::new(
            [(0.0, 0.9), (max_step, 0.9)],
            6,
            4,
            BLACK.mix(0.5).stroke_width(1),
        ))?;
        for (i, (label, band)) in series.iter().enumerate() {
            let c = color(i);
            let outline: Vec<(f64, f64)> = band
                .steps
                .iter()
                .zip(&band.max)
                .map(|(&x, &y)| (x, y))
                .chain(
                    band.steps
                        .iter()
                        .zip(&band.min)
                        .rev()
                        .map(|(&x, &y)| (x, y)),
                )
                .collect();
            chart.draw_series(std::iter::once(Polygon::new(outline, c.mix(0.18).filled())))?;
            chart
                .draw_series(LineSeries::new(
                    band.steps.iter().zip(&band.mean).map(|(&x, &y)| (x, y)),
                    c.stroke_width(2),
                ))?
                .label(format!("{label} ({} seeds)", band.seeds))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
        }
        if !series.is_empty() {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .border_style(BLACK)
                .background_style(WHITE.mix(0.85))
                .draw()?;
        }
        Ok(())
    })
}

/// Collision percentage per group: the mean as a bar, the seeds' min-max as a whisker.
pub fn collision_bars(path: &Path, title: &str, bars: &[Bar]) -> anyhow::Result<()> {
    let width = (140 * bars.len() as u32 + 160).max(640);
    draw_atomic(path, (width, 520), |root| {
        let top = bars
            .iter()
            .map(|b| b.stats.max)
            .fold(10.0f64, f64::max)
            .min(100.0)
            * 1.12;
        let n = bars.len().max(1);
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..n as f64, 0.0..top)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            // Bars are labelled at their centres below; the axis' own tick labels would not be.
            .x_label_formatter(&|_| String::new())
            .y_desc("collisions during training (%)")
            .draw()?;
        let label_font =
            TextStyle::from(("sans-serif", 15).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
        let value_font = TextStyle::from(("sans-serif", 15).into_font())
            .pos(Pos::new(HPos::Center, VPos::Bottom));
        for (i, bar) in bars.iter().enumerate() {
            let x = i as f64;
            let c = color(i);
            chart.draw_series(std::iter::once(Rectangle::new(
                [(x + 0.2, 0.0), (x + 0.8, bar.stats.mean)],
                c.mix(0.8).filled(),
            )))?;
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(x + 0.5, bar.stats.min), (x + 0.5, bar.stats.max)],
                BLACK.stroke_width(2),
            )))?;
            for y in [bar.stats.min, bar.stats.max] {
                chart.draw_series(std::iter::once(PathElement::new(
                    vec![(x + 0.42, y), (x + 0.58, y)],
                    BLACK.stroke_width(2),
                )))?;
            }
            let (px, py) = chart.backend_coord(&(x + 0.5, bar.stats.max.max(bar.stats.mean)));
            root.draw(&Text::new(
                format!("{:.1}%", bar.stats.mean),
                (px, py - 4),
                value_font.clone(),
            ))?;
            let (px, py) = chart.backend_coord(&(x + 0.5, 0.0));
            root.draw(&Text::new(
                bar.label.clone(),
                (px, py + 8),
                label_font.clone(),
            ))?;
        }
        Ok(())
    })
}

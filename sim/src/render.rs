//! PNG of a task: side view (x-z) and top view (x-y) of the fixture, the seated part (blue), and
//! TCP trajectories (one colour each) with the part's outline drawn along them every 200 ms. The side view is the
//! section at y = 0, the top view the section just below the fixture's top surface.
//! Coordinates are base-frame millimetres.

use crate::cell::Sim;
use crate::geometry::Piece;
use anyhow::Context;
use nalgebra::Vector3;
use plotters::prelude::*;
use shared::Pose;
use std::path::Path;

/// 2D convex hull (monotone chain) of projected corners.
fn hull(mut pts: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: (f64, f64), a: (f64, f64), b: (f64, f64)| {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    let mut lower: Vec<(f64, f64)> = Vec::new();
    for &p in &pts {
        while lower.len() >= 2 && cross(lower[lower.len() - 2], lower[lower.len() - 1], p) <= 0.0 {
            lower.pop();
        }
        lower.push(p);
    }
    let mut upper: Vec<(f64, f64)> = Vec::new();
    for &p in pts.iter().rev() {
        while upper.len() >= 2 && cross(upper[upper.len() - 2], upper[upper.len() - 1], p) <= 0.0 {
            upper.pop();
        }
        upper.push(p);
    }
    lower.pop();
    upper.pop();
    lower.extend(upper);
    lower
}

fn outline(
    piece: &Piece,
    to_world: &dyn Fn(&Vector3<f64>) -> Vector3<f64>,
    view: usize,
) -> Vec<(f64, f64)> {
    let pts = piece
        .corners
        .iter()
        .map(|c| {
            let w = to_world(c) * 1e3;
            if view == 0 { (w.x, w.z) } else { (w.x, w.y) }
        })
        .collect();
    let mut h = hull(pts);
    if let Some(&first) = h.first() {
        h.push(first);
    }
    h
}

/// Renders `sim`'s task and `trajectories` (TCP poses, base frame) to `out` (PNG, written to a
/// temporary file and renamed).
pub fn render(sim: &Sim, trajectories: &[Vec<Pose>], out: &Path) -> anyhow::Result<()> {
    let g = sim.geometry();
    let origin = g.fixture_origin;
    let fixture_world = |c: &Vector3<f64>| c + origin;
    // View bounds: the fixture plus the trajectories.
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    let mut grow = |p: Vector3<f64>| {
        lo = lo.inf(&p);
        hi = hi.sup(&p);
    };
    for piece in &g.fixture {
        piece
            .corners
            .iter()
            .for_each(|c| grow(fixture_world(c) * 1e3));
    }
    for t in trajectories {
        for p in t {
            grow(p.position * 1e3);
        }
    }
    for piece in &g.part {
        piece
            .corners
            .iter()
            .for_each(|c| grow(g.seated.transform_point(c) * 1e3));
    }
    let pad = 5.0;
    let tmp = out.with_extension("png.tmp.png");
    {
        let root = BitMapBackend::new(&tmp, (1600, 800)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.titled(
            &format!("{}: {}", sim.task().name, sim.task().description),
            ("sans-serif", 20),
        )?;
        let panels = root.split_evenly((1, 2));
        let palette = [&RED, &GREEN, &MAGENTA, &CYAN, &BLACK, &full_palette::ORANGE];
        for (view, panel) in panels.iter().enumerate() {
            let (ylo, yhi, label) = if view == 0 {
                (lo.z, hi.z, "z (mm)")
            } else {
                (lo.y, hi.y, "y (mm)")
            };
            // Equal scales on both axes.
            let span = (hi.x - lo.x).max(yhi - ylo) + 2.0 * pad;
            let cx = (hi.x + lo.x) / 2.0;
            let cy = (yhi + ylo) / 2.0;
            let mut chart = ChartBuilder::on(panel)
                .caption(
                    if view == 0 {
                        "side view (x-z)"
                    } else {
                        "top view (x-y)"
                    },
                    ("sans-serif", 16),
                )
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(45)
                .build_cartesian_2d(
                    cx - span / 2.0..cx + span / 2.0,
                    cy - span / 2.0..cy + span / 2.0,
                )?;
            chart
                .configure_mesh()
                .x_desc("x (mm)")
                .y_desc(label)
                .light_line_style(WHITE.mix(0.0))
                .draw()?;
            // Side view: the section at y = 0; top view: the section just below the top surface.
            let cut: Vec<&Piece> = g
                .fixture
                .iter()
                .filter(|pc| {
                    let axis = if view == 0 { 1 } else { 2 };
                    let at = if view == 0 { 0.0 } else { -0.0005 };
                    let lo = pc
                        .corners
                        .iter()
                        .map(|c| c[axis])
                        .fold(f64::INFINITY, f64::min);
                    let hi = pc
                        .corners
                        .iter()
                        .map(|c| c[axis])
                        .fold(f64::NEG_INFINITY, f64::max);
                    lo <= at && at <= hi
                })
                .collect();
            for piece in &cut {
                chart.draw_series(std::iter::once(Polygon::new(
                    outline(piece, &fixture_world, view),
                    RGBColor(200, 200, 200).filled(),
                )))?;
            }
            for piece in &cut {
                chart.draw_series(std::iter::once(PathElement::new(
                    outline(piece, &fixture_world, view),
                    RGBColor(120, 120, 120),
                )))?;
            }
            let draw_part = |chart: &mut ChartContext<'_, _, _>,
                             pose: &Pose,
                             style: ShapeStyle|
             -> anyhow::Result<()> {
                let world = |c: &Vector3<f64>| pose.transform_point(c);
                for piece in &g.part {
                    chart.draw_series(std::iter::once(PathElement::new(
                        outline(piece, &world, view),
                        style,
                    )))?;
                }
                Ok(())
            };
            for (i, t) in trajectories.iter().enumerate() {
                let color = palette[i % palette.len()];
                for p in t.iter().step_by(100) {
                    draw_part(&mut chart, p, color.mix(0.25).stroke_width(1))?;
                }
                chart.draw_series(LineSeries::new(
                    t.iter().map(|p| {
                        let w = p.position * 1e3;
                        if view == 0 { (w.x, w.z) } else { (w.x, w.y) }
                    }),
                    color.stroke_width(2),
                ))?;
            }
            draw_part(&mut chart, &g.seated, BLUE.stroke_width(2))?;
        }
        root.present()?;
    }
    std::fs::rename(&tmp, out).with_context(|| format!("renaming to {}", out.display()))?;
    Ok(())
}

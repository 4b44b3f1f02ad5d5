//! Step-by-step traces of evaluation trials (`learner eval --trace FILE`): one CSV row per
//! trial start and per step, with the state in physical units and the action that was sent, so
//! a stalled or jammed trial can be read axis by axis (which gain, which selection, which
//! motion offset the policy held while the part stopped moving).
//!
//! Columns:
//! - `group`, `trial` (both from 1), `seed` (the trial's reset seed), `step` (0 = the state after
//!   the reset, no action), `end` (`success`, `collision` or `time_limit` on a trial's last row,
//!   else empty), `reward` (of this step);
//! - `goal_mm`, `goal_deg`: distance and angle from the TCP to the goal;
//! - `goal_x_mm`, `goal_y_mm`, `goal_z_mm`: goal minus TCP, base frame;
//! - `sub_x_mm`, `sub_y_mm`, `sub_z_mm`, `sub_deg`: the subgoal the controller tracked, minus
//!   TCP (rotation as an angle);
//! - `v_x_mm_s`, `v_y_mm_s`, `v_z_mm_s`: TCP velocity;
//! - `f_x`, `f_y`, `f_z` (N), `t_x`, `t_y`, `t_z` (Nm): the measured wrench;
//! - the action's 14 controller dimensions in [-1, 1] (the layout of `controller_rt::law::GainMap`):
//!   `a_x` .. `a_rz` (motion offset, times the configured maximum twist), `kp_pos`, `kp_force`
//!   (exponents of the gains' ranges: -1 the lowest gain, 1 the highest), `s_x` .. `s_rz`
//!   (selection: -1 force control, 1 position control).
//!
//! [`plot`] draws a trace: distance, angle and force over the steps of every trial.

use super::env::{EpisodeEnd, StepState};
use super::run::outcome_name;
use plotters::prelude::*;
use shared::messages::CONTROLLER_ACTION_DIM;
use std::path::Path;

/// One row of an evaluation trace (see the module docs for the columns).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TraceRow {
    pub group: u32,
    pub trial: u32,
    pub seed: u64,
    pub step: u32,
    pub end: String,
    pub reward: f64,
    pub goal_mm: f64,
    pub goal_deg: f64,
    pub goal_x_mm: f64,
    pub goal_y_mm: f64,
    pub goal_z_mm: f64,
    pub sub_x_mm: f64,
    pub sub_y_mm: f64,
    pub sub_z_mm: f64,
    pub sub_deg: f64,
    pub v_x_mm_s: f64,
    pub v_y_mm_s: f64,
    pub v_z_mm_s: f64,
    pub f_x: f64,
    pub f_y: f64,
    pub f_z: f64,
    pub t_x: f64,
    pub t_y: f64,
    pub t_z: f64,
    pub a_x: Option<f64>,
    pub a_y: Option<f64>,
    pub a_z: Option<f64>,
    pub a_rx: Option<f64>,
    pub a_ry: Option<f64>,
    pub a_rz: Option<f64>,
    pub kp_pos: Option<f64>,
    pub kp_force: Option<f64>,
    pub s_x: Option<f64>,
    pub s_y: Option<f64>,
    pub s_z: Option<f64>,
    pub s_rx: Option<f64>,
    pub s_ry: Option<f64>,
    pub s_rz: Option<f64>,
}

/// The trace's header (the field names of [`TraceRow`]), for a trace without rows.
pub const TRACE_HEADER: [&str; 38] = [
    "group",
    "trial",
    "seed",
    "step",
    "end",
    "reward",
    "goal_mm",
    "goal_deg",
    "goal_x_mm",
    "goal_y_mm",
    "goal_z_mm",
    "sub_x_mm",
    "sub_y_mm",
    "sub_z_mm",
    "sub_deg",
    "v_x_mm_s",
    "v_y_mm_s",
    "v_z_mm_s",
    "f_x",
    "f_y",
    "f_z",
    "t_x",
    "t_y",
    "t_z",
    "a_x",
    "a_y",
    "a_z",
    "a_rx",
    "a_ry",
    "a_rz",
    "kp_pos",
    "kp_force",
    "s_x",
    "s_y",
    "s_z",
    "s_rx",
    "s_ry",
    "s_rz",
];

fn norm3(v: &[f64]) -> f64 {
    v[..3].iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// Which trial a row belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrialId {
    /// Start-pose group, from 1.
    pub group: u32,
    /// Trial within the group, from 1.
    pub trial: u32,
    /// The trial's reset seed.
    pub seed: u64,
}

impl TraceRow {
    /// The row of trial `id` at `step`: `state` after the step, `action` the controller
    /// dimensions that were sent (`None` for the reset row).
    pub fn new(
        id: TrialId,
        step: u32,
        state: &StepState,
        action: Option<&[f32]>,
        reward: f64,
        end: Option<EpisodeEnd>,
    ) -> Self {
        let mm = |m: f64| m * 1e3;
        let g = &state.goal_error;
        let s = &state.subgoal_error;
        let a = |i: usize| {
            action
                .filter(|a| a.len() >= CONTROLLER_ACTION_DIM)
                .map(|a| f64::from(a[i].clamp(-1.0, 1.0)))
        };
        Self {
            group: id.group,
            trial: id.trial,
            seed: id.seed,
            step,
            end: end.map(outcome_name).unwrap_or_default().to_owned(),
            reward,
            goal_mm: mm(norm3(g)),
            goal_deg: norm3(&g[3..]).to_degrees(),
            goal_x_mm: mm(g[0]),
            goal_y_mm: mm(g[1]),
            goal_z_mm: mm(g[2]),
            sub_x_mm: mm(s[0]),
            sub_y_mm: mm(s[1]),
            sub_z_mm: mm(s[2]),
            sub_deg: norm3(&s[3..]).to_degrees(),
            v_x_mm_s: mm(state.twist[0]),
            v_y_mm_s: mm(state.twist[1]),
            v_z_mm_s: mm(state.twist[2]),
            f_x: state.wrench[0],
            f_y: state.wrench[1],
            f_z: state.wrench[2],
            t_x: state.wrench[3],
            t_y: state.wrench[4],
            t_z: state.wrench[5],
            a_x: a(0),
            a_y: a(1),
            a_z: a(2),
            a_rx: a(3),
            a_ry: a(4),
            a_rz: a(5),
            kp_pos: a(6),
            kp_force: a(7),
            s_x: a(8),
            s_y: a(9),
            s_z: a(10),
            s_rx: a(11),
            s_ry: a(12),
            s_rz: a(13),
        }
    }
}

/// The colour of a trial by its end: success green, collision red, time limit grey.
fn end_colour(end: &str) -> RGBColor {
    match end {
        "success" => RGBColor(44, 160, 44),
        "collision" => RGBColor(214, 39, 40),
        _ => RGBColor(120, 120, 120),
    }
}

/// What a plot panel draws of a row.
type Quantity = dyn Fn(&TraceRow) -> f64;

/// Draws the trace as a PNG at `path`: three panels over the steps of every trial (distance to
/// the goal, angle to the goal, force magnitude), each trial one line coloured by its end, so
/// where trials stall, jam or collide shows at a glance.
pub fn plot(path: &Path, rows: &[TraceRow], title: &str) -> anyhow::Result<()> {
    let mut trials: Vec<&[TraceRow]> = Vec::new();
    let mut start = 0;
    for i in 1..=rows.len() {
        if i == rows.len() || rows[i].step == 0 {
            if i > start {
                trials.push(&rows[start..i]);
            }
            start = i;
        }
    }
    let force = |r: &TraceRow| norm3(&[r.f_x, r.f_y, r.f_z]);
    let panels: [(&str, &Quantity); 3] = [
        ("distance to goal (mm)", &|r: &TraceRow| r.goal_mm),
        ("angle to goal (deg)", &|r: &TraceRow| r.goal_deg),
        ("force |f| (N)", &force),
    ];
    let max_step = rows.iter().map(|r| r.step).max().unwrap_or(1).max(1);
    let count = |e: &str| {
        trials
            .iter()
            .filter(|t| t.last().is_some_and(|r| r.end == e))
            .count()
    };
    let caption = format!(
        "{title}: {} trials, {} successes (green), {} collisions (red), {} time limits (grey)",
        trials.len(),
        count("success"),
        count("collision"),
        count("time_limit")
    );
    crate::experiment::plots::draw_atomic(path, (1000, 1100), |root| {
        let root = root.titled(&caption, ("sans-serif", 18))?;
        let areas = root.split_evenly((3, 1));
        for (area, (label, value)) in areas.iter().zip(panels) {
            let top = rows.iter().map(value).fold(1e-3f64, f64::max) * 1.05;
            let mut chart = ChartBuilder::on(area)
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(60)
                .build_cartesian_2d(0u32..max_step, 0.0..top)?;
            chart
                .configure_mesh()
                .light_line_style(TRANSPARENT)
                .x_desc("step (20 Hz)")
                .y_desc(label)
                .draw()?;
            for t in &trials {
                let colour = end_colour(t.last().map_or("", |r| r.end.as_str()));
                chart.draw_series(LineSeries::new(
                    t.iter().map(|r| (r.step, value(r))),
                    colour.mix(0.45).stroke_width(1),
                ))?;
            }
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_header_names_every_field_in_order() {
        let mut w = csv::Writer::from_writer(Vec::new());
        w.serialize(TraceRow::default()).unwrap();
        let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
        let header = text.lines().next().unwrap();
        assert_eq!(header, TRACE_HEADER.join(","));
    }

    #[test]
    fn a_row_converts_units_and_leaves_the_reset_rows_action_empty() {
        let state = StepState {
            goal_error: [0.003, -0.004, 0.0, 0.0, 0.0, 0.1],
            subgoal_error: [0.001, 0.0, 0.0, 0.0, 0.0, 0.0],
            twist: [0.01, 0.0, -0.002, 0.0, 0.0, 0.0],
            wrench: [1.0, 2.0, -3.0, 0.1, 0.2, 0.3],
        };
        let id = TrialId {
            group: 2,
            trial: 3,
            seed: 7,
        };
        let reset = TraceRow::new(id, 0, &state, None, 0.0, None);
        assert!((reset.goal_mm - 5.0).abs() < 1e-9);
        assert!((reset.goal_deg - 0.1f64.to_degrees()).abs() < 1e-9);
        assert!((reset.v_z_mm_s + 2.0).abs() < 1e-9);
        assert_eq!(reset.f_z, -3.0);
        assert_eq!(reset.end, "");
        assert_eq!(reset.a_x, None);
        let mut action = vec![0.0f32; CONTROLLER_ACTION_DIM + 12];
        action[6] = 0.5;
        action[13] = 1.5; // out of range: the environment clamps it, and so does the trace
        let last = TraceRow::new(
            id,
            9,
            &state,
            Some(&action),
            -1.0,
            Some(EpisodeEnd::TimeLimit),
        );
        assert_eq!(last.kp_pos, Some(0.5));
        assert_eq!(last.s_rz, Some(1.0));
        assert_eq!(last.end, "time_limit");
    }
}

//! The scripted expert: knows the geometry, plans the tilt-enter-rotate-push path
//! ([`crate::planner`]), adds seeded noise, and executes it in the simulator through the servo
//! model, so a demonstration is what the TCP really did. Demonstrations are written in the column
//! layout of UR's RTDE recorder (`timestamp,actual_TCP_pose_0,...,actual_TCP_pose_5`, rotation
//! vector pose), at the full 500 Hz unless decimated.

use crate::cell::Sim;
use crate::planner::{self, LPath};
use crate::sensor::gaussian;
use anyhow::Context;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared::{CONTROL_PERIOD_S, Pose};
use std::io::Write;
use std::path::Path;

/// Clearance the planned path keeps from the fixture, m.
pub const PLAN_MARGIN: f64 = 0.0001;
/// Ticks the expert holds the final push before it stops recording.
const HOLD_TICKS: usize = 150;

/// The phases of a demonstration, in order (the topology every task of the class shares).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Free motion from the start to above the slot, tilting to the entry tilt.
    Approach,
    /// Down the slot at the entry tilt (the toe first).
    Enter,
    /// Tilt back to upright beside the lip (about the toe's top edge).
    Rotate,
    /// Slide along the floor so the toes go under the lips into the pockets.
    Slide,
    /// Press to the seated pose.
    Push,
}

/// A planned command trajectory: one TCP command per 2 ms tick.
#[derive(Clone, Debug)]
pub struct Plan {
    pub commands: Vec<Pose>,
    pub phases: Vec<Phase>,
    /// Entry tilt used, rad.
    pub tilt: f64,
}

/// An executed demonstration.
#[derive(Clone, Debug)]
pub struct Demo {
    /// Recorded TCP pose per tick (time s, pose base frame), starting at the start pose.
    pub samples: Vec<(f64, Pose)>,
    pub seated: bool,
    /// Largest |component| of the measured wrench over the demonstration (N, Nm).
    pub max_wrench: [f64; 6],
    /// Largest |component| of the true contact wrench.
    pub max_true_wrench: [f64; 6],
    pub tilt: f64,
    pub phases: Vec<Phase>,
}

/// The expert of one task: the planned path family, reused for every demonstration.
pub struct Expert {
    path: LPath,
}

/// Outcome of replaying a command sequence through a simulator.
#[derive(Clone, Debug)]
pub struct Replay {
    pub seated: bool,
    pub max_wrench: [f64; 6],
    pub max_true_wrench: [f64; 6],
    /// Whether any measured wrench component went over the task's `max_wrench`.
    pub over_limit: bool,
    /// TCP poses seen.
    pub poses: Vec<Pose>,
}

fn smoothstep(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * (3.0 - 2.0 * s)
}

fn update_max(max: &mut [f64; 6], w: &[f64; 6]) {
    for i in 0..6 {
        max[i] = max[i].max(w[i].abs());
    }
}

/// Appends the ticks of one phase moving along `poses` (a polyline) with the given speeds.
fn push_phase(
    plan: &mut Plan,
    phase: Phase,
    poses: &[Pose],
    speed: f64,
    angular_speed: f64,
    min_time: f64,
) {
    if poses.len() < 2 {
        return;
    }
    let mut cumulative = vec![0.0];
    for w in poses.windows(2) {
        let t = (w[0].distance(&w[1]) / speed).max(w[0].angle_to(&w[1]) / angular_speed);
        cumulative.push(cumulative.last().copied().unwrap_or(0.0) + t);
    }
    let total = cumulative.last().copied().unwrap_or(0.0).max(min_time);
    let scale = total / cumulative.last().copied().unwrap_or(1.0).max(1e-12);
    // Smoothstep doubles the peak speed of a linear profile at its midpoint: stretch by 1.5.
    let duration = total * 1.5;
    let ticks = (duration / CONTROL_PERIOD_S).ceil().max(1.0) as usize;
    let mut seg = 0;
    for k in 1..=ticks {
        let s = smoothstep(k as f64 / ticks as f64) * total / scale;
        while seg + 2 < cumulative.len() && s > cumulative[seg + 1] {
            seg += 1;
        }
        let (t0, t1) = (cumulative[seg], cumulative[seg + 1]);
        let u = if t1 > t0 { (s - t0) / (t1 - t0) } else { 1.0 };
        plan.commands
            .push(poses[seg].interpolate(&poses[seg + 1], u.clamp(0.0, 1.0)));
        plan.phases.push(phase);
    }
}

impl Expert {
    /// Plans the path family of `sim`'s task.
    pub fn new(sim: &Sim) -> anyhow::Result<Expert> {
        let ex = &sim.task().expert;
        let max_tilt = (ex.tilt_deg + 3.0 * ex.tilt_noise_deg).to_radians();
        let path = planner::plan(sim.geometry(), PLAN_MARGIN, max_tilt)
            .with_context(|| format!("task {}: planning the expert's path", sim.task().name))?;
        Ok(Expert { path })
    }

    pub fn path(&self) -> &LPath {
        &self.path
    }

    /// Plans commands from `start` with the noise drawn from `rng` (`noisy = false`: the
    /// nominal path).
    pub fn plan(&self, sim: &Sim, start: &Pose, rng: &mut ChaCha8Rng, noisy: bool) -> Plan {
        let task = sim.task();
        let ex = &task.expert;
        let g = sim.geometry();
        let n = |rng: &mut ChaCha8Rng, sd: f64| if noisy { gaussian(rng) * sd } else { 0.0 };
        let tilt = (ex.tilt_deg.to_radians() + n(rng, ex.tilt_noise_deg.to_radians()))
            .clamp(0.0, self.path.max_tilt);
        let speed_scale = if noisy {
            rng.random_range(0.8..1.2)
        } else {
            1.0
        };
        // A small constant offset of the in-groove waypoints (x and up only: down is the floor).
        let groove_offset =
            Vector3::new(n(rng, ex.groove_noise), 0.0, n(rng, ex.groove_noise).abs());
        let axis = self.path.entry_axis;
        let along = |h: f64| axis * (h / axis.z.max(0.1));
        let bottom = self.path.pose(g, tilt);
        let bottom = Pose::new(bottom.position + groove_offset, bottom.orientation);
        let above = Pose::new(
            bottom.position
                + along(self.path.entry_height + ex.approach_height)
                + Vector3::new(
                    n(rng, ex.approach_noise),
                    n(rng, ex.approach_noise),
                    n(rng, ex.approach_noise).abs(),
                ),
            bottom.orientation,
        );
        // On the slot's axis just above the fixture, so the descent is along the axis.
        let mouth = Pose::new(
            bottom.position + along(self.path.entry_height),
            bottom.orientation,
        );
        let mut plan = Plan {
            commands: Vec::new(),
            phases: Vec::new(),
            tilt,
        };
        let free = ex.free_speed * speed_scale;
        let slow = ex.contact_speed * speed_scale;
        let ang = ex.angular_speed * speed_scale;
        push_phase(
            &mut plan,
            Phase::Approach,
            &[*start, above, mouth],
            free,
            ang * 3.0,
            0.2,
        );
        push_phase(&mut plan, Phase::Enter, &[mouth, bottom], slow, ang, 0.1);
        let mut rotate = vec![bottom];
        for &(th, _) in &self.path.lifts {
            if th < tilt {
                let p = self.path.pose(g, th);
                // The offset fades out before the slide.
                let fade = if tilt > 0.0 { th / tilt } else { 0.0 };
                rotate.push(Pose::new(p.position + groove_offset * fade, p.orientation));
            }
        }
        push_phase(&mut plan, Phase::Rotate, &rotate, slow, ang, 0.2);
        let slide: Vec<Pose> = (0..=8)
            .map(|i| self.path.slide_pose(g, i as f64 / 8.0))
            .collect();
        push_phase(&mut plan, Phase::Slide, &slide, slow, ang, 0.1);
        let last = slide.last().copied().unwrap_or(bottom);
        let seated = sim.target_pose();
        let pushed = Pose::new(seated.position - axis * ex.push_depth, seated.orientation);
        push_phase(&mut plan, Phase::Push, &[last, pushed], slow, ang, 0.1);
        for _ in 0..HOLD_TICKS {
            plan.commands.push(pushed);
            plan.phases.push(Phase::Push);
        }
        plan
    }

    /// Executes one demonstration from `start`: resets the sim there, streams the plan through
    /// the servo, records the TCP.
    pub fn demonstrate(&self, sim: &mut Sim, start: &Pose, rng: &mut ChaCha8Rng) -> Demo {
        let plan = self.plan(sim, start, rng, true);
        sim.reset(start);
        let mut samples = vec![(0.0, sim.sensors().pose)];
        let mut max_wrench = [0.0; 6];
        let mut max_true = [0.0; 6];
        for cmd in &plan.commands {
            let s = sim.step(cmd);
            samples.push((s.time_s, s.pose));
            update_max(&mut max_wrench, &s.wrench);
            update_max(&mut max_true, &s.truth.wrench);
        }
        Demo {
            samples,
            seated: sim.sensors().truth.seated,
            max_wrench,
            max_true_wrench: max_true,
            tilt: plan.tilt,
            phases: plan.phases,
        }
    }

    /// `k` demonstrations from random start poses, seeded by `seed`. A noisy draw that does not
    /// seat the part (rare) is redrawn, up to `3 k` attempts in all.
    pub fn demonstrations(&self, sim: &mut Sim, k: usize, seed: u64) -> anyhow::Result<Vec<Demo>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut demos = Vec::with_capacity(k);
        let mut attempts = 0;
        while demos.len() < k {
            attempts += 1;
            anyhow::ensure!(
                attempts <= 3 * k.max(1),
                "task {}: only {} of {} demonstrations seated the part",
                sim.task().name,
                demos.len(),
                attempts - 1
            );
            let start = sim.sample_start_pose();
            let demo = self.demonstrate(sim, &start, &mut rng);
            let limit = sim.task().max_wrench;
            if demo.seated && (0..6).all(|i| demo.max_wrench[i] < limit[i]) {
                demos.push(demo);
            }
        }
        Ok(demos)
    }
}

/// Streams `commands` through `sim` from a reset at the first one, then holds the last for
/// `hold_ticks`.
pub fn replay(sim: &mut Sim, commands: &[Pose], hold_ticks: usize) -> Replay {
    let mut out = Replay {
        seated: false,
        max_wrench: [0.0; 6],
        max_true_wrench: [0.0; 6],
        over_limit: false,
        poses: Vec::with_capacity(commands.len() + hold_ticks),
    };
    let Some(first) = commands.first() else {
        return out;
    };
    sim.reset(first);
    let limit = sim.task().max_wrench;
    let last = *commands.last().unwrap_or(first);
    for cmd in commands
        .iter()
        .chain(std::iter::repeat_n(&last, hold_ticks))
    {
        let s = sim.step(cmd);
        update_max(&mut out.max_wrench, &s.wrench);
        update_max(&mut out.max_true_wrench, &s.truth.wrench);
        out.poses.push(s.pose);
    }
    out.over_limit = (0..6).any(|i| out.max_wrench[i] >= limit[i]);
    out.seated = sim.sensors().truth.seated;
    out
}

/// The CSV header of UR's RTDE recorder for the TCP pose.
pub const CSV_HEADER: &str = "timestamp,actual_TCP_pose_0,actual_TCP_pose_1,actual_TCP_pose_2,\
actual_TCP_pose_3,actual_TCP_pose_4,actual_TCP_pose_5";

/// Writes samples as an RTDE-recorder CSV, keeping every `decimate`-th sample (1 = 500 Hz).
/// Written to a temporary file and renamed, so a reader never sees half a file.
pub fn write_csv(path: &Path, samples: &[(f64, Pose)], decimate: usize) -> anyhow::Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(dir) = dir {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let tmp = path.with_extension("csv.tmp");
    {
        let file =
            std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let mut w = std::io::BufWriter::new(file);
        writeln!(w, "{CSV_HEADER}")?;
        let step = decimate.max(1);
        let n = samples.len();
        for (i, (t, pose)) in samples.iter().enumerate() {
            // Keep the last sample so the demonstration ends where the part seated.
            if i % step != 0 && i + 1 != n {
                continue;
            }
            let ur = pose.to_ur();
            writeln!(
                w,
                "{t:.4},{:.7},{:.7},{:.7},{:.7},{:.7},{:.7}",
                ur[0], ur[1], ur[2], ur[3], ur[4], ur[5]
            )?;
        }
        w.flush()?;
    }
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}

/// Reads an RTDE-recorder CSV with (at least) `timestamp` and `actual_TCP_pose_0..5` columns, in
/// any order. Errors name the file, line and column.
pub fn read_csv(path: &Path) -> anyhow::Result<Vec<(f64, Pose)>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read demonstration", path.display()))?;
    let mut lines = text.lines().enumerate();
    let (_, header) = lines
        .next()
        .ok_or_else(|| anyhow::anyhow!("{}:1: empty file", path.display()))?;
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let find = |name: &str| {
        cols.iter().position(|c| *c == name).ok_or_else(|| {
            anyhow::anyhow!(
                "{}:1: column `{name}` is missing from the header",
                path.display()
            )
        })
    };
    let t_col = find("timestamp")?;
    let pose_cols: Vec<usize> = (0..6)
        .map(|i| find(&format!("actual_TCP_pose_{i}")))
        .collect::<anyhow::Result<_>>()?;
    let mut out = Vec::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let get = |c: usize, name: &str| -> anyhow::Result<f64> {
            let raw = fields.get(c).ok_or_else(|| {
                anyhow::anyhow!("{}:{}: column `{name}` is missing", path.display(), i + 1)
            })?;
            raw.parse::<f64>().map_err(|_| {
                anyhow::anyhow!(
                    "{}:{}: column `{name}`: `{raw}` is not a number",
                    path.display(),
                    i + 1
                )
            })
        };
        let t = get(t_col, "timestamp")?;
        let mut ur = [0.0; 6];
        for (k, &c) in pose_cols.iter().enumerate() {
            ur[k] = get(c, &format!("actual_TCP_pose_{k}"))?;
        }
        let pose =
            Pose::from_ur(ur).map_err(|e| anyhow::anyhow!("{}:{}: {e}", path.display(), i + 1))?;
        out.push((t, pose));
    }
    anyhow::ensure!(!out.is_empty(), "{}: no samples", path.display());
    Ok(out)
}

/// Resamples a recorded trajectory (any rate) to one pose per 2 ms tick by interpolation.
pub fn resample_to_ticks(samples: &[(f64, Pose)]) -> Vec<Pose> {
    let Some(&(t0, _)) = samples.first() else {
        return Vec::new();
    };
    let t_end = samples.last().map_or(t0, |s| s.0);
    let n = ((t_end - t0) / CONTROL_PERIOD_S).round() as usize;
    let mut out = Vec::with_capacity(n + 1);
    let mut j = 0;
    for k in 0..=n {
        let t = t0 + k as f64 * CONTROL_PERIOD_S;
        while j + 2 < samples.len() && samples[j + 1].0 < t {
            j += 1;
        }
        if j + 1 >= samples.len() {
            out.push(samples[j].1);
            continue;
        }
        let (ta, pa) = samples[j];
        let (tb, pb) = samples[j + 1];
        let u = if tb > ta {
            ((t - ta) / (tb - ta)).clamp(0.0, 1.0)
        } else {
            1.0
        };
        out.push(pa.interpolate(&pb, u));
    }
    out
}

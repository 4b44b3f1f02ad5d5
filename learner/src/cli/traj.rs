//! `learner traj`: fit DMPs to demonstrations, adapt them (ADMP), plot the variants, benchmark.

use crate::demos::{self, Demonstration};
use crate::dmp::{Admp, AdmpParams, CartesianDmp, FitOptions, Profile, RolloutOptions, Variant};
use anyhow::{Context, bail};
use clap::{Args, Subcommand, ValueEnum};
use shared::Pose;
use shared::config::{DmpConfig, LearnerConfig};
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct TrajArgs {
    #[command(subcommand)]
    pub command: TrajCommand,
}

#[derive(Debug, Subcommand)]
pub enum TrajCommand {
    /// Fit one DMP per demonstration (the base profile) and write it as JSON.
    Fit(FitArgs),
    /// Roll the profile out from a new start to a new goal with ADMP parameters; write CSV.
    Adapt(AdaptArgs),
    /// PNG like the paper's Figure 4: original, vanilla, C_t only, omega only, both.
    Plot(PlotArgs),
    /// Time a DMP fit + 1,000-step rollout (run with --release).
    Bench(BenchArgs),
}

#[derive(Debug, Args)]
pub struct FitArgs {
    /// Demonstration CSV files or directories of them.
    #[arg(long, num_args = 1.., required = true)]
    pub demos: Vec<PathBuf>,
    #[arg(long)]
    pub out: PathBuf,
    /// learner.toml whose [dmp] table is used (defaults otherwise).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum VariantArg {
    Both,
    CouplingOnly,
    OmegaOnly,
    Vanilla,
}

impl From<VariantArg> for Variant {
    fn from(v: VariantArg) -> Self {
        match v {
            VariantArg::Both => Variant::Both,
            VariantArg::CouplingOnly => Variant::CouplingOnly,
            VariantArg::OmegaOnly => Variant::OmegaOnly,
            VariantArg::Vanilla => Variant::Vanilla,
        }
    }
}

#[derive(Debug, Args)]
pub struct AdaptArgs {
    #[arg(long)]
    pub model: PathBuf,
    /// Start pose: `x,y,z,rx,ry,rz` (m, rotation vector) or `x,y,z,qx,qy,qz,qw`.
    #[arg(long, allow_hyphen_values = true)]
    pub start: String,
    /// Goal pose, same forms as --start.
    #[arg(long, allow_hyphen_values = true)]
    pub goal: String,
    /// C per DoF, six values in [-1, 1].
    #[arg(long, allow_hyphen_values = true)]
    pub coupling: Option<String>,
    /// delta-omega per DoF, six values in [-1, 1].
    #[arg(long, allow_hyphen_values = true)]
    pub omega: Option<String>,
    #[arg(long, value_enum, default_value = "both")]
    pub variant: VariantArg,
    /// CSV with columns demo,t,x,y,z,qx,qy,qz,qw.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct PlotArgs {
    #[arg(long)]
    pub model: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
    /// Which DMP of the profile.
    #[arg(long, default_value_t = 0)]
    pub demo: usize,
    /// New goal = demonstrated goal shifted by `dx,dy,dz` (m).
    #[arg(long, allow_hyphen_values = true, default_value = "0.02,0,0")]
    pub goal_shift: String,
    #[arg(long, allow_hyphen_values = true, default_value = "1,1,1,1,1,1")]
    pub coupling: String,
    #[arg(long, allow_hyphen_values = true, default_value = "0.5,0,0.5,0,0,0")]
    pub omega: String,
    /// Plane: two of x, y, z.
    #[arg(long, default_value = "xz")]
    pub plane: String,
}

#[derive(Debug, Args)]
pub struct BenchArgs {
    #[arg(long, default_value_t = 200)]
    pub iterations: usize,
}

pub fn run(args: TrajArgs) -> anyhow::Result<()> {
    match args.command {
        TrajCommand::Fit(a) => fit(a),
        TrajCommand::Adapt(a) => adapt(a),
        TrajCommand::Plot(a) => plot(a),
        TrajCommand::Bench(a) => bench(a),
    }
}

/// The `[dmp]` table of a learner config, or the defaults.
pub fn dmp_config(path: Option<&Path>) -> anyhow::Result<DmpConfig> {
    Ok(match path {
        Some(p) => shared::config::load::<LearnerConfig>(p)?.dmp,
        None => DmpConfig::default(),
    })
}

/// Parses `n` comma-separated numbers; `what` names the argument in errors.
pub fn numbers(text: &str, n: usize, what: &str) -> anyhow::Result<Vec<f64>> {
    let v: Vec<f64> = text
        .split(',')
        .enumerate()
        .map(|(i, s)| {
            let x: f64 = s.trim().parse().with_context(|| {
                format!("{what}: value {} `{}` is not a number", i + 1, s.trim())
            })?;
            if !x.is_finite() {
                bail!("{what}: value {} is not finite", i + 1);
            }
            Ok(x)
        })
        .collect::<anyhow::Result<_>>()?;
    if v.len() != n {
        bail!("{what}: {} values, expected {n}", v.len());
    }
    Ok(v)
}

/// `x,y,z,rx,ry,rz` or `x,y,z,qx,qy,qz,qw`.
pub fn parse_pose(text: &str, what: &str) -> anyhow::Result<Pose> {
    let count = text.split(',').count();
    match count {
        6 => Ok(Pose::from_ur(
            numbers(text, 6, what)?.try_into().expect("6"),
        )?),
        7 => Ok(
            Pose::from_array(numbers(text, 7, what)?.try_into().expect("7"))
                .with_context(|| format!("{what}: bad quaternion"))?,
        ),
        n => bail!("{what}: {n} values; expected x,y,z,rx,ry,rz or x,y,z,qx,qy,qz,qw"),
    }
}

fn params(coupling: Option<&str>, omega: Option<&str>) -> anyhow::Result<AdmpParams> {
    let mut a = [0.0; 12];
    for (text, off, what) in [(coupling, 0, "--coupling"), (omega, 6, "--omega")] {
        if let Some(t) = text {
            for (i, v) in numbers(t, 6, what)?.into_iter().enumerate() {
                if !(-1.0..=1.0).contains(&v) {
                    bail!("{what}: value {} = {v} is outside [-1, 1]", i + 1);
                }
                a[off + i] = v;
            }
        }
    }
    Ok(AdmpParams::from_action(&a))
}

fn fit(a: FitArgs) -> anyhow::Result<()> {
    let cfg = dmp_config(a.config.as_deref())?;
    let demos = demos::load_all(&a.demos)?;
    let admp = Admp::fit(&demos, &cfg)?;
    for (d, dmp) in demos.iter().zip(&admp.dmps) {
        let (p, q) = reproduction_error(dmp, d)?;
        println!(
            "{}: {} samples, {:.2} s; reproduction RMS {:.3} mm, {:.3} deg",
            d.source,
            d.len(),
            d.duration(),
            p * 1e3,
            q.to_degrees()
        );
    }
    let profile = Profile {
        admp,
        sources: demos.iter().map(|d| d.source.clone()).collect(),
    };
    profile.save(&a.out)?;
    println!("wrote {} ({} DMPs)", a.out.display(), demos.len());
    Ok(())
}

/// RMS position (m) and angle (rad) between the DMP's reproduction and its demonstration.
pub fn reproduction_error(dmp: &CartesianDmp, d: &Demonstration) -> anyhow::Result<(f64, f64)> {
    let mut o = RolloutOptions::new(dmp.start, dmp.goal);
    o.horizon = 1.0;
    let r = dmp.rollout(&o)?;
    let target = d.resampled(dmp.resample_len);
    let n = target.len().min(r.poses.len()) as f64;
    let (mut p, mut q) = (0.0, 0.0);
    for (a, b) in r.poses.iter().zip(&target) {
        p += a.distance(b).powi(2);
        q += a.angle_to(b).powi(2);
    }
    Ok(((p / n).sqrt(), (q / n).sqrt()))
}

fn adapt(a: AdaptArgs) -> anyhow::Result<()> {
    let profile = Profile::load(&a.model)?;
    let start = parse_pose(&a.start, "--start")?;
    let goal = parse_pose(&a.goal, "--goal")?;
    let p = params(a.coupling.as_deref(), a.omega.as_deref())?;
    let rollouts = profile
        .admp
        .adapt(start, goal, &p, a.variant.into(), |_| {})?;
    let mut out = String::from("demo,t,x,y,z,qx,qy,qz,qw\n");
    for (k, r) in rollouts.iter().enumerate() {
        for (t, pose) in r.times.iter().zip(&r.poses) {
            let v = pose.to_array();
            out.push_str(&format!(
                "{k},{t},{},{},{},{},{},{},{}\n",
                v[0], v[1], v[2], v[3], v[4], v[5], v[6]
            ));
        }
    }
    demos::write_atomic(&a.out, out.as_bytes())
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    let end = rollouts[0].poses.last().expect("non-empty rollout");
    println!(
        "wrote {} ({} rollouts x {} samples); end {:.3} mm / {:.3} deg from the goal",
        a.out.display(),
        rollouts.len(),
        rollouts[0].poses.len(),
        end.distance(&goal) * 1e3,
        end.angle_to(&goal).to_degrees()
    );
    Ok(())
}

fn plot(a: PlotArgs) -> anyhow::Result<()> {
    use plotters::prelude::*;
    let profile = Profile::load(&a.model)?;
    let Some(dmp) = profile.admp.dmps.get(a.demo) else {
        bail!(
            "--demo {}: the profile has {} DMPs",
            a.demo,
            profile.admp.dmps.len()
        );
    };
    let axis = |c: char| match c {
        'x' => Ok(0usize),
        'y' => Ok(1),
        'z' => Ok(2),
        _ => bail!("--plane: `{c}` is not x, y or z"),
    };
    let chars: Vec<char> = a.plane.chars().collect();
    if chars.len() != 2 {
        bail!("--plane: expected two axes such as xz");
    }
    let (i, j) = (axis(chars[0])?, axis(chars[1])?);
    let shift = numbers(&a.goal_shift, 3, "--goal-shift")?;
    let goal = Pose::new(
        dmp.goal.position + nalgebra::Vector3::new(shift[0], shift[1], shift[2]),
        dmp.goal.orientation,
    );
    let p = params(Some(&a.coupling), Some(&a.omega))?;
    let original = dmp.reproduce()?;
    let xy = |poses: &[Pose]| -> Vec<(f64, f64)> {
        poses
            .iter()
            .map(|q| (q.position[i] * 1e3, q.position[j] * 1e3))
            .collect()
    };
    let mut curves = Vec::new();
    for v in Variant::ALL {
        let o = crate::dmp::rollout_options(dmp, dmp.start, goal, &p, v, &profile.admp.scales);
        curves.push((v, xy(&dmp.rollout(&o)?.poses)));
    }
    let orig = xy(&original.poses);
    let all = orig.iter().chain(curves.iter().flat_map(|c| c.1.iter()));
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let pad = 0.05 * (x1 - x0).max(y1 - y0).max(1.0);
    let tmp = a.out.with_extension("tmp.png");
    {
        let root = BitMapBackend::new(&tmp, (1200, 900)).into_drawing_area();
        root.fill(&WHITE)?;
        let names = ["x", "y", "z"];
        for (area, (v, curve)) in root.split_evenly((2, 2)).iter().zip(&curves) {
            let mut chart = ChartBuilder::on(area)
                .caption(format!("{} DMP", v.label()), ("sans-serif", 22))
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(55)
                .build_cartesian_2d((x0 - pad)..(x1 + pad), (y0 - pad)..(y1 + pad))?;
            chart
                .configure_mesh()
                .x_desc(format!("{} (mm)", names[i]))
                .y_desc(format!("{} (mm)", names[j]))
                .draw()?;
            chart
                .draw_series(LineSeries::new(orig.clone(), GREEN.stroke_width(2)))?
                .label("original")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], GREEN));
            chart
                .draw_series(LineSeries::new(curve.clone(), BLUE.stroke_width(2)))?
                .label(v.label())
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
            let og = (dmp.goal.position[i] * 1e3, dmp.goal.position[j] * 1e3);
            let ng = (goal.position[i] * 1e3, goal.position[j] * 1e3);
            chart.draw_series([
                Cross::new(og, 8, BLUE.stroke_width(3)),
                Cross::new(ng, 8, RED.stroke_width(3)),
            ])?;
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
        }
        root.present()?;
    }
    std::fs::rename(&tmp, &a.out).with_context(|| format!("cannot write {}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    Ok(())
}

fn bench(a: BenchArgs) -> anyhow::Result<()> {
    use crate::demos::synthetic;
    let d = synthetic::l_insertion(1, &Default::default(), &synthetic::goal(), 125.0);
    let opts = FitOptions::default();
    let n = a.iterations.max(1);
    let mut fit_s = 0.0;
    let mut roll_s = 0.0;
    for _ in 0..n {
        let t = std::time::Instant::now();
        let dmp = CartesianDmp::fit(std::slice::from_ref(&d), &opts)?;
        fit_s += t.elapsed().as_secs_f64();
        let mut o = RolloutOptions::new(dmp.start, dmp.goal);
        o.horizon = 1.0;
        o.dt = Some(1.0 / 1000.0);
        o.substeps = 1;
        let t = std::time::Instant::now();
        let r = dmp.rollout(&o)?;
        roll_s += t.elapsed().as_secs_f64();
        assert_eq!(r.poses.len(), 1001);
    }
    println!("| what (50 basis functions, 6 DoF) | mean time |");
    println!("| --- | --- |");
    println!(
        "| fit ({} samples resampled to {}) | {:.1} us |",
        d.len(),
        opts.resample_len,
        fit_s / n as f64 * 1e6
    );
    println!(
        "| rollout, 1,000 RK4 steps | {:.1} us |",
        roll_s / n as f64 * 1e6
    );
    println!(
        "| fit + rollout (target < 1 ms) | {:.1} us |",
        (fit_s + roll_s) / n as f64 * 1e6
    );
    Ok(())
}

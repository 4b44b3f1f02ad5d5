//! DMP and ADMP behaviour on synthetic L-insertion demonstrations (approach, tilt, rotate, push).

use learner::demos::synthetic::{self, Variation};
use learner::demos::{Demonstration, resample};
use learner::dmp::{
    Admp, AdmpParams, AdmpScales, CartesianDmp, FitOptions, Profile, RolloutOptions, Variant,
};
use nalgebra::{UnitQuaternion, Vector3};
use shared::Pose;

fn demo(seed: u64) -> Demonstration {
    synthetic::l_insertion(seed, &Variation::default(), &synthetic::goal(), 125.0)
}

fn fit(d: &Demonstration) -> CartesianDmp {
    CartesianDmp::fit(std::slice::from_ref(d), &FitOptions::default()).unwrap()
}

/// RMS position (m) and orientation (rad) distance between two equally long sequences.
fn rms(a: &[Pose], b: &[Pose]) -> (f64, f64) {
    assert_eq!(a.len(), b.len());
    let n = a.len() as f64;
    let p = a
        .iter()
        .zip(b)
        .map(|(x, y)| x.distance(y).powi(2))
        .sum::<f64>()
        / n;
    let r = a
        .iter()
        .zip(b)
        .map(|(x, y)| x.angle_to(y).powi(2))
        .sum::<f64>()
        / n;
    (p.sqrt(), r.sqrt())
}

fn max_dev(a: &[Pose], b: &[Pose]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| x.distance(y))
        .fold(0.0, f64::max)
}

fn moved_goal() -> Pose {
    let g = synthetic::goal();
    Pose::new(
        g.position + Vector3::new(0.02, -0.01, 0.005),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 5f64.to_radians())) * g.orientation,
    )
}

#[test]
fn fitted_dmp_reproduces_its_demonstration() {
    let d = demo(1);
    let dmp = fit(&d);
    let mut o = RolloutOptions::new(dmp.start, dmp.goal);
    o.horizon = 1.0;
    let r = dmp.rollout(&o).unwrap();
    // The default rollout samples on the grid of the resampled demonstration.
    let target = resample(&d.times, &d.poses, dmp.resample_len);
    assert_eq!(r.poses.len(), target.len());
    let (p, q) = rms(&r.poses, &target);
    println!(
        "reproduction RMS: {:.3} mm, {:.4} deg",
        p * 1e3,
        q.to_degrees()
    );
    assert!(p < 1e-3, "position RMS {p} m");
    assert!(
        q < 0.5f64.to_radians(),
        "orientation RMS {} deg",
        q.to_degrees()
    );
    // The demonstration really moves (the test is not trivially satisfied).
    assert!(d.poses[0].distance(d.poses.last().unwrap()) > 0.04);
    assert!(d.poses[0].angle_to(d.poses.last().unwrap()) > 20f64.to_radians());
    // Times are reported in seconds of the demonstration.
    assert!((r.times.last().unwrap() - d.duration()).abs() < 1e-9);
}

#[test]
fn a_changed_goal_and_start_are_reached_with_unit_quaternions() {
    let d = demo(2);
    let dmp = fit(&d);
    let goal = moved_goal();
    let start = Pose::new(
        dmp.start.position + Vector3::new(-0.01, 0.01, 0.0),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.05, 0.0, 0.0)) * dmp.start.orientation,
    );
    let r = dmp.rollout(&RolloutOptions::new(start, goal)).unwrap();
    let end = r.poses.last().unwrap();
    assert!(r.poses[0].distance(&start) < 1e-12);
    assert!(
        end.distance(&goal) < 1e-4,
        "goal missed by {} m",
        end.distance(&goal)
    );
    assert!(
        end.angle_to(&goal) < 0.1f64.to_radians(),
        "goal orientation missed by {} deg",
        end.angle_to(&goal).to_degrees()
    );
    for p in &r.poses {
        assert!((p.orientation.quaternion().norm() - 1.0).abs() < 1e-12);
    }
    // The shape is kept: the path still dips below the goal height only at the end and has the
    // demonstration's tilt in the middle.
    let mid = &r.poses[(0.3 * (dmp.resample_len - 1) as f64) as usize];
    assert!(mid.angle_to(&goal) > 15f64.to_radians());
}

#[test]
fn rollout_does_not_depend_on_the_step_size() {
    let d = demo(3);
    let dmp = fit(&d);
    let mut o = RolloutOptions::new(dmp.start, moved_goal());
    o.coupling = [0.5, -0.5, 0.5, 2.0, -2.0, 2.0];
    o.weight_offsets = [0.003, -0.002, 0.001, 0.02, 0.01, -0.01];
    let coarse = dmp.rollout(&o).unwrap();
    o.substeps *= 2;
    let fine = dmp.rollout(&o).unwrap();
    // Halved output spacing as well: compare at the common samples.
    let dt = 1.0 / (dmp.resample_len - 1) as f64;
    o.dt = Some(dt / 2.0);
    let finer = dmp.rollout(&o).unwrap();
    let finer_common: Vec<Pose> = finer.poses.iter().step_by(2).copied().collect();
    let a = max_dev(&coarse.poses, &fine.poses);
    let b = max_dev(&coarse.poses, &finer_common);
    let ang = coarse
        .poses
        .iter()
        .zip(&finer_common)
        .map(|(x, y)| x.angle_to(y))
        .fold(0.0, f64::max);
    println!("step halved: {a:e} m; spacing halved too: {b:e} m, {ang:e} rad");
    assert!(a < 1e-4 && b < 1e-4, "{a} {b}");
    assert!(
        a < 1e-6 && b < 1e-6,
        "RK4 should be far inside the bar: {a} {b}"
    );
    assert!(ang < 1e-6);
    // A single Euler-size step (no substeps, coarse spacing) must still be close: RK4 at h sqrt(K)
    // = 0.16.
    o.dt = Some(4.0 * dt);
    o.substeps = 1;
    let coarsest = dmp.rollout(&o).unwrap();
    let common: Vec<Pose> = coarse.poses.iter().step_by(4).copied().collect();
    assert!(max_dev(&common, &coarsest.poses) < 1e-4);
}

#[test]
fn coupling_deflects_the_path_locally_and_keeps_the_goal() {
    let d = demo(4);
    let dmp = fit(&d);
    let goal = moved_goal();
    let scales = AdmpScales::default();
    let vanilla = dmp.rollout(&RolloutOptions::new(dmp.start, goal)).unwrap();
    let params = AdmpParams {
        coupling: [1.0, 0.0, -1.0, 0.0, 1.0, 0.0],
        omega: [0.0; 6],
    };
    let o = learner::dmp::rollout_options(&dmp, dmp.start, goal, &params, Variant::Both, &scales);
    let coupled = dmp.rollout(&o).unwrap();
    // Documented effect: deflection ~ coupling_scale C s / K, in the sign of C, fading with s.
    let k = dmp.stiffness;
    let expect = scales.coupling_scale[0] / k; // at s ~ 1
    let dx: Vec<f64> = coupled
        .poses
        .iter()
        .zip(&vanilla.poses)
        .map(|(c, v)| c.position.x - v.position.x)
        .collect();
    let dz_max = coupled
        .poses
        .iter()
        .zip(&vanilla.poses)
        .map(|(c, v)| c.position.z - v.position.z)
        .fold(0.0, f64::min);
    let dx_max = dx.iter().copied().fold(0.0, f64::max);
    println!(
        "coupling: max dx {:.3} mm (C/K = {:.3} mm)",
        dx_max * 1e3,
        expect * 1e3
    );
    assert!(
        dx_max > 0.3 * expect && dx_max < 1.5 * expect,
        "{dx_max} vs {expect}"
    );
    assert!(
        dz_max < -0.3 * expect,
        "z deflection {dz_max} should follow C_z < 0"
    );
    assert!(
        dx.iter().all(|&v| v > -1e-7),
        "+C_x must not push towards -x"
    );
    // Rotation about base y in the sign of C_ry.
    let ry = coupled
        .poses
        .iter()
        .zip(&vanilla.poses)
        .map(|(c, v)| v.error_to(c)[4])
        .fold(0.0, f64::max);
    assert!(ry > 0.3 * scales.coupling_scale[4] / k);
    // Fades out: the end is the goal.
    let end = coupled.poses.last().unwrap();
    assert!(end.distance(&goal) < 1e-4 && end.angle_to(&goal) < 0.1f64.to_radians());
    // The effect is local: half-way through the phase the deflection has shrunk with s.
    let half = dx.len() / 3 * 2;
    assert!(dx[half].abs() < 0.5 * dx_max);
}

#[test]
fn omega_changes_the_shape_globally_and_keeps_the_goal() {
    let d = demo(5);
    let dmp = fit(&d);
    let goal = moved_goal();
    let scales = AdmpScales::default();
    let vanilla = dmp.rollout(&RolloutOptions::new(dmp.start, goal)).unwrap();
    let params = AdmpParams {
        coupling: [1.0; 6],
        omega: [0.5, 0.0, 0.0, 0.0, 0.0, 0.0],
    };
    let run = |v: Variant| {
        let o = learner::dmp::rollout_options(&dmp, dmp.start, goal, &params, v, &scales);
        dmp.rollout(&o).unwrap()
    };
    let omega = run(Variant::OmegaOnly);
    let coupling = run(Variant::CouplingOnly);
    let both = run(Variant::Both);
    let vanilla2 = run(Variant::Vanilla);
    assert_eq!(
        vanilla2.poses, vanilla.poses,
        "vanilla ignores both parameters"
    );
    let spread = dmp.weight_spread()[0];
    let dev_omega = max_dev(&omega.poses, &vanilla.poses);
    let dev_coupling = max_dev(&coupling.poses, &vanilla.poses);
    println!(
        "max deviation from vanilla: omega {:.2} mm (sigma_x {:.2} mm), coupling {:.3} mm",
        dev_omega * 1e3,
        spread * 1e3,
        dev_coupling * 1e3
    );
    // Documented effect: x moves by ~ delta omega_scale sigma s, in the sign of delta.
    assert!(dev_omega > 0.2 * 0.5 * spread, "{dev_omega}");
    assert!(
        omega
            .poses
            .iter()
            .zip(&vanilla.poses)
            .all(|(a, b)| a.position.x - b.position.x > -1e-7)
    );
    assert!(dev_omega > 3.0 * dev_coupling, "omega is the global change");
    assert!(max_dev(&both.poses, &vanilla.poses) > dev_omega * 0.9);
    for r in [&omega, &coupling, &both] {
        let end = r.poses.last().unwrap();
        assert!(end.distance(&goal) < 1e-4 && end.angle_to(&goal) < 0.1f64.to_radians());
    }
}

#[test]
fn temporal_scale_slows_down_the_same_path() {
    let d = demo(6);
    let dmp = fit(&d);
    let mut o = RolloutOptions::new(dmp.start, moved_goal());
    let r1 = dmp.rollout(&o).unwrap();
    o.tau = 2.0;
    let r2 = dmp.rollout(&o).unwrap();
    assert_eq!(r2.poses.len(), 2 * r1.poses.len() - 1);
    let r2_common: Vec<Pose> = r2.poses.iter().step_by(2).copied().collect();
    assert!(max_dev(&r1.poses, &r2_common) < 1e-6);
    assert!((r2.times.last().unwrap() - 2.0 * r1.times.last().unwrap()).abs() < 1e-9);
}

#[test]
fn several_demonstrations_fit_one_mean_dmp_and_admp_adapts_each() {
    let demos = synthetic::l_insertion_set(3, 10, &Variation::default(), 125.0);
    let dmp = CartesianDmp::fit(&demos, &FitOptions::default()).unwrap();
    let mut o = RolloutOptions::new(dmp.start, dmp.goal);
    o.horizon = 1.0;
    let r = dmp.rollout(&o).unwrap();
    for d in &demos {
        let (p, q) = rms(&r.poses, &d.resampled(dmp.resample_len));
        // One DMP for all: close to each (their starts differ by a few mm), not exact.
        assert!(p < 6e-3 && q < 3f64.to_radians(), "{p} {q}");
    }
    let admp = Admp::fit(&demos, &Default::default()).unwrap();
    let goal = moved_goal();
    let start = demos[0].poses[0];
    let profile = admp
        .adapt(start, goal, &AdmpParams::default(), Variant::Both, |_| {})
        .unwrap();
    assert_eq!(profile.len(), 3);
    for r in &profile {
        assert!(r.poses[0].distance(&start) < 1e-12);
        assert!(r.poses.last().unwrap().distance(&goal) < 1e-4);
    }
    // The three demonstrations differ, so do their adapted rollouts.
    assert!(max_dev(&profile[0].poses, &profile[1].poses) > 1e-4);
}

#[test]
fn profile_save_load_round_trip_gives_identical_rollouts() {
    let demos = synthetic::l_insertion_set(2, 20, &Variation::default(), 125.0);
    let admp = Admp::fit(&demos, &Default::default()).unwrap();
    let profile = Profile {
        admp,
        sources: demos.iter().map(|d| d.source.clone()).collect(),
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("profile.json");
    profile.save(&path).unwrap();
    let back = Profile::load(&path).unwrap();
    assert_eq!(back, profile);
    let p = AdmpParams::from_action(&[0.3; 12]);
    let a = profile
        .admp
        .adapt(demos[0].poses[0], moved_goal(), &p, Variant::Both, |_| {});
    let b = back
        .admp
        .adapt(demos[0].poses[0], moved_goal(), &p, Variant::Both, |_| {});
    assert_eq!(a.unwrap(), b.unwrap());

    // A corrupted value is named by its field path.
    let text = std::fs::read_to_string(&path).unwrap();
    let bad = text.replacen("\"duration\": ", "\"duration\": -", 1);
    let e = Profile::parse(&bad, "p.json").unwrap_err().to_string();
    assert!(
        e.contains("p.json") && e.contains("dmps[0].duration"),
        "{e}"
    );
    let e = Profile::parse("{\"format\": 3", "p.json")
        .unwrap_err()
        .to_string();
    assert!(e.contains("p.json:1:"), "{e}");
}

#[test]
fn too_few_samples_for_the_basis_is_an_error_naming_the_source() {
    let d = demo(7);
    let short =
        Demonstration::new("short.csv", d.times[..20].to_vec(), d.poses[..20].to_vec()).unwrap();
    let e = CartesianDmp::fit(&[short], &FitOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("short.csv") && e.contains("20 samples") && e.contains("50 basis"),
        "{e}"
    );
}

/// The simulator's scripted demonstrations of the base task (RTDE-recorder layout), when the
/// `sim` crate has written them to `configs/demos/`; skipped (with a note) otherwise.
#[test]
fn simulator_demonstrations_fit_to_the_reproduction_bar() {
    let dir = shared::workspace_root().join("configs/demos");
    if !dir.is_dir() {
        println!("{} absent: nothing to fit", dir.display());
        return;
    }
    let demos = learner::demos::load_all(&[dir]).unwrap();
    for d in &demos {
        let dmp = fit(d);
        let mut o = RolloutOptions::new(dmp.start, dmp.goal);
        o.horizon = 1.0;
        let r = dmp.rollout(&o).unwrap();
        let (p, q) = rms(&r.poses, &d.resampled(dmp.resample_len));
        println!("{}: {:.3} mm, {:.3} deg", d.source, p * 1e3, q.to_degrees());
        assert!(
            p < 1e-3 && q < 0.5f64.to_radians(),
            "{}: {p} m {q} rad",
            d.source
        );
        let goal = moved_goal();
        let end = *dmp
            .rollout(&RolloutOptions::new(dmp.start, goal))
            .unwrap()
            .poses
            .last()
            .unwrap();
        assert!(end.distance(&goal) < 1e-4);
    }
}

/// `omega_mode = "scale"` stretches the demonstration's own deviation from the spring path where
/// it happens, late in the phase too, where `shift` has faded: the reading that lets A1's
/// demonstrations lower A4's longer foot further behind the lip (docs/trajectory.md).
#[test]
fn scale_mode_stretches_the_late_deviation_where_shift_has_faded() {
    use shared::config::OmegaMode;
    let d = demo(5);
    let dmp = fit(&d);
    let goal = dmp.goal;
    let vanilla = dmp.reproduce().unwrap();
    let params = AdmpParams {
        coupling: [0.0; 6],
        omega: [0.5, 0.0, 0.0, 0.0, 0.0, 0.0],
    };
    let run = |mode: OmegaMode, p: &AdmpParams| {
        let scales = AdmpScales {
            omega_mode: mode,
            ..AdmpScales::default()
        };
        let o =
            learner::dmp::rollout_options(&dmp, dmp.start, goal, p, Variant::OmegaOnly, &scales);
        dmp.rollout(&o).unwrap()
    };
    let zero = run(OmegaMode::Scale, &AdmpParams::default());
    assert_eq!(zero.poses, vanilla.poses, "delta 0 is the demonstration");
    let scaled = run(OmegaMode::Scale, &params);
    let shifted = run(OmegaMode::Shift, &params);
    // The position DMP is linear in its forcing term: against the spring alone (weights 0),
    // scaling the weights scales the path's deviation by the same factor, at every sample.
    let mut o = RolloutOptions::new(dmp.start, goal);
    o.weight_scales = [0.0; 6];
    let spring = dmp.rollout(&o).unwrap();
    let factor = 0.5f64.exp();
    let dx =
        |r: &learner::dmp::Rollout, i: usize| r.poses[i].position.x - spring.poses[i].position.x;
    for i in 0..vanilla.poses.len() {
        assert!(
            (dx(&scaled, i) - factor * dx(&vanilla, i)).abs() < 1e-9,
            "sample {i}: {} vs {}",
            dx(&scaled, i),
            factor * dx(&vanilla, i)
        );
    }
    // In the late half of the motion (DMP time 0.5 to 1; the samples run to 2) `shift`'s offset
    // has faded with the phase, `scale`'s change has not.
    let n = vanilla.poses.len();
    let late = n / 4..n / 2;
    let change = |r: &learner::dmp::Rollout| {
        late.clone()
            .map(|i| (r.poses[i].position.x - vanilla.poses[i].position.x).abs())
            .fold(0.0, f64::max)
    };
    let demo_late = late
        .clone()
        .map(|i| dx(&vanilla, i).abs())
        .fold(0.0, f64::max);
    let (sc, sh) = (change(&scaled), change(&shifted));
    println!(
        "late x: demonstration's deviation from the spring {:.2} mm; change by scale {:.2} mm, by shift {:.2} mm",
        demo_late * 1e3,
        sc * 1e3,
        sh * 1e3
    );
    assert!(
        demo_late > 1e-3,
        "the synthetic demonstration deviates late: {demo_late}"
    );
    assert!(sc > 0.5 * (factor - 1.0) * demo_late, "{sc}");
    let shift_max = max_dev(&shifted.poses, &vanilla.poses);
    assert!(
        sh < 0.5 * shift_max,
        "shift's change has faded by then: {sh} vs its largest {shift_max}"
    );
    for r in [&scaled, &shifted] {
        let end = r.poses.last().unwrap();
        assert!(end.distance(&goal) < 1e-4 && end.angle_to(&goal) < 0.1f64.to_radians());
    }
}

#[test]
fn profiles_written_before_omega_mode_load_as_shift() {
    use shared::config::OmegaMode;
    let demos = synthetic::l_insertion_set(2, 21, &Variation::default(), 125.0);
    let cfg = shared::config::DmpConfig {
        omega_mode: OmegaMode::Scale,
        ..Default::default()
    };
    let profile = Profile {
        admp: Admp::fit(&demos, &cfg).unwrap(),
        sources: demos.iter().map(|d| d.source.clone()).collect(),
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("profile.json");
    profile.save(&path).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("\"omega_mode\": \"scale\""), "{text:.300}");
    assert_eq!(
        Profile::load(&path).unwrap().admp.scales.omega_mode,
        OmegaMode::Scale
    );
    let old = text.replacen("\"omega_mode\": \"scale\",", "", 1);
    assert_ne!(old, text);
    let back = Profile::parse(&old, "old.json").unwrap();
    assert_eq!(back.admp.scales.omega_mode, OmegaMode::Shift);
}

//! The behaviour issue 3 asks the simulator to show: the expert inserts every task, a straight
//! line does not, A1's demonstrations need adaptation on A2-A4, no tunnelling, force reading,
//! determinism, snapshot/restore, and clear errors for bad task files.

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shared::Pose;
use sim::expert::{self, Expert, Phase, replay};
use sim::{Sim, load_task};

const ALL: [&str; 6] = ["l-a1", "l-a2", "l-a3", "l-a4", "usb", "plug"];
const L_TASKS: [&str; 4] = ["l-a1", "l-a2", "l-a3", "l-a4"];

fn sim_of(name: &str, seed: u64) -> Sim {
    Sim::new(&load_task(name).unwrap(), seed).unwrap()
}

fn demo_of(name: &str, seed: u64) -> (Sim, expert::Demo) {
    let mut sim = sim_of(name, seed);
    let expert = Expert::new(&sim).unwrap();
    let mut demos = expert.demonstrations(&mut sim, 1, seed).unwrap();
    (sim, demos.remove(0))
}

fn under_limit(max: &[f64; 6], limit: &[f64; 6]) -> bool {
    (0..6).all(|i| max[i] < limit[i])
}

#[test]
fn sim_is_send_and_snapshots_clone() {
    fn send<T: Send>() {}
    fn clone<T: Clone + Send>() {}
    send::<Sim>();
    clone::<sim::Snapshot>();
}

#[test]
fn every_shipped_task_loads() {
    let names = sim::task_names();
    for name in ALL {
        assert!(names.iter().any(|n| n == name), "{name} missing: {names:?}");
        load_task(name).unwrap();
    }
}

/// Each task's demonstration, written as an RTDE CSV, read back and replayed through the servo
/// model of a fresh simulator, seats the part with every wrench component under the limit.
#[test]
fn scripted_demonstrations_replayed_seat_every_task() {
    let dir = tempfile::tempdir().unwrap();
    for name in ALL {
        let (_, demo) = demo_of(name, 7);
        assert!(demo.seated, "{name}: the expert did not seat the part");
        let path = dir.path().join(format!("{name}.csv"));
        expert::write_csv(&path, &demo.samples, 1).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with(expert::CSV_HEADER), "{name}: header");
        let samples = expert::read_csv(&path).unwrap();
        assert_eq!(samples.len(), demo.samples.len());
        let commands = expert::resample_to_ticks(&samples);
        let mut sim = sim_of(name, 99);
        let r = replay(&mut sim, &commands, 200);
        let limit = sim.task().max_wrench;
        assert!(r.seated, "{name}: replayed demonstration did not seat");
        assert!(
            under_limit(&r.max_wrench, &limit),
            "{name}: wrench {:?} over {:?}",
            r.max_wrench,
            limit
        );
    }
}

/// Straight line (linear position, slerp orientation) from a start pose to the target, then
/// held: it jams on the lip or goes over the force limit.
#[test]
fn straight_line_fails_on_every_l_task() {
    for name in L_TASKS {
        let mut sim = sim_of(name, 3);
        for _ in 0..8 {
            let start = sim.sample_start_pose();
            let target = sim.target_pose();
            let n = 1500;
            let commands: Vec<Pose> = (0..=n)
                .map(|k| start.interpolate(&target, k as f64 / n as f64))
                .collect();
            let r = replay(&mut sim, &commands, 300);
            assert!(
                !r.seated || r.over_limit,
                "{name}: a straight line from {start:?} inserted the part"
            );
        }
    }
}

/// A1's demonstrations shifted to end at the new task's target fail on A2, A3 and A4; each
/// task's own demonstrations have the same phase sequence as A1's.
#[test]
fn a1_demonstrations_need_adaptation_and_share_the_topology() {
    let (a1_sim, a1) = demo_of("l-a1", 11);
    let a1_target = a1_sim.target_pose();
    let a1_commands: Vec<Pose> = a1.samples.iter().map(|s| s.1).collect();
    let topology = |phases: &[Phase]| {
        let mut seq: Vec<Phase> = phases.to_vec();
        seq.dedup();
        seq
    };
    let expected = vec![
        Phase::Approach,
        Phase::Enter,
        Phase::Rotate,
        Phase::Slide,
        Phase::Push,
    ];
    assert_eq!(topology(&a1.phases), expected);
    for name in ["l-a2", "l-a3", "l-a4"] {
        let mut sim = sim_of(name, 11);
        let shift = sim.target_pose().position - a1_target.position;
        let shifted: Vec<Pose> = a1_commands
            .iter()
            .map(|p| Pose::new(p.position + shift, p.orientation))
            .collect();
        let r = replay(&mut sim, &shifted, 300);
        assert!(
            !r.seated || r.over_limit,
            "{name}: A1's shifted demonstration inserted the part without adaptation"
        );
        let (_, own) = demo_of(name, 11);
        assert!(own.seated, "{name}");
        assert_eq!(topology(&own.phases), expected, "{name}");
        // The recorded trajectory really tilts (toe down) and comes back upright.
        let pitch = |p: &Pose| {
            let tilt = p.orientation * sim.target_pose().orientation.inverse();
            shared::pose::rotation_vector(&tilt).y.to_degrees()
        };
        let max_pitch = own
            .samples
            .iter()
            .map(|s| pitch(&s.1))
            .fold(f64::MIN, f64::max);
        let end_pitch = pitch(&own.samples.last().unwrap().1);
        assert!(max_pitch > 3.0, "{name}: max pitch {max_pitch}");
        assert!(end_pitch.abs() < 1.0, "{name}: end pitch {end_pitch}");
    }
}

/// A part 1.5 mm thicker than its slot, pushed straight down onto the slot at the maximum force,
/// stays on top: no tunnelling through the thin walls.
#[test]
fn oversized_part_cannot_be_pushed_in() {
    let mut task = load_task("l-a1").unwrap();
    task.part.stem_thickness = task.groove.slot_thickness + 0.0015;
    task.part.feet[0].width = task.part.stem_thickness;
    let mut sim = Sim::new(&task, 5).unwrap();
    let expert = Expert::new(&sim_of("l-a1", 5)).unwrap();
    let target = sim.target_pose();
    let slide_out = expert.path().slide_out;
    let above = Pose::new(
        target.position + Vector3::new(slide_out, 0.0, task.groove.depth + 0.003),
        target.orientation,
    );
    sim.reset(&above);
    // Top surface contact at the fixture top; the wrist then presses with max_wrench[2].
    let f_max = task.max_wrench[2];
    let press_z = target.position.z + task.groove.depth - f_max / task.wrist.linear_stiffness;
    let pressed = Pose::new(
        Vector3::new(above.position.x, above.position.y, press_z),
        above.orientation,
    );
    let mut max_f: f64 = 0.0;
    for k in 0..1500 {
        let cmd = above.interpolate(&pressed, (k as f64 / 500.0).min(1.0));
        let s = sim.step(&cmd);
        max_f = max_f.max(s.wrench[2]);
    }
    let top = target.position.z + task.groove.depth;
    let bottom = sim.part_pose().position.z;
    assert!(
        bottom > top - 0.0005,
        "part went {:.2} mm into the slot",
        (top - bottom) * 1e3
    );
    assert!(
        max_f > 0.8 * f_max,
        "pressed with {max_f} N, expected about {f_max}"
    );
    assert!(!sim.sensors().truth.seated);
}

/// Pressing the part onto a flat surface with the wrist's known stiffness and a known offset
/// reads k * offset within 10%; in free motion the reading is noise only.
#[test]
fn force_reading_matches_stiffness_times_offset_and_is_noise_in_free_motion() {
    let mut task = load_task("l-a1").unwrap();
    // A wide lip block gives a flat top surface right of the slot.
    task.groove.wall = 0.04;
    let mut sim = Sim::new(&task, 8).unwrap();
    let target = sim.target_pose();
    let top = target.position.z + task.groove.depth;
    let above = Pose::new(
        Vector3::new(task.groove.origin[0] + 0.012, 0.0, top + 0.005),
        target.orientation,
    );
    sim.reset(&above);

    // Free motion: 30 mm sideways and back at up to 5 cm/s.
    let side = Pose::new(
        above.position + Vector3::new(0.0, 0.03, 0.0),
        above.orientation,
    );
    let mut readings = Vec::new();
    for k in 0..1200 {
        let u = (k as f64 / 600.0).min(2.0);
        let u = if u > 1.0 { 2.0 - u } else { u };
        let s = sim.step(&above.interpolate(&side, u));
        readings.push(s.wrench[2]);
        assert!(!s.contact);
    }
    let mean = readings.iter().sum::<f64>() / readings.len() as f64;
    let max = readings.iter().map(|x| x.abs()).fold(0.0, f64::max);
    let noise = task.sensor.force_noise_std;
    assert!(mean.abs() < 0.5 * noise, "free-motion mean {mean}");
    assert!(max < 6.0 * noise + 0.05, "free-motion peak {max}");

    let offset = 0.0005;
    let pressed = Pose::new(
        Vector3::new(above.position.x, 0.0, top - offset),
        above.orientation,
    );
    let mut last = None;
    for k in 0..1500 {
        let cmd = above.interpolate(&pressed, (k as f64 / 500.0).min(1.0));
        last = Some(sim.step(&cmd).clone());
    }
    let s = last.unwrap();
    let expected = task.wrist.linear_stiffness * offset;
    assert!(
        (s.wrench[2] - expected).abs() < 0.1 * expected,
        "read {} N, expected {expected} N",
        s.wrench[2]
    );
    assert!(
        (s.truth.wrench[2] - expected).abs() < 0.1 * expected,
        "contact force {} N, expected {expected} N",
        s.truth.wrench[2]
    );
    assert!(s.contact);
}

/// Same seed, same demonstration and readings, bit for bit; another seed differs.
#[test]
fn same_seed_same_trajectory_bit_for_bit() {
    let run = |seed: u64| {
        let (sim, demo) = demo_of("l-a1", seed);
        let poses: Vec<[f64; 6]> = demo.samples.iter().map(|s| s.1.to_ur()).collect();
        (poses, sim.sensors().wrench)
    };
    let a = run(21);
    let b = run(21);
    assert_eq!(a.0, b.0);
    assert_eq!(a.1, b.1);
    let c = run(22);
    assert_ne!(a.0, c.0);
}

/// A snapshot taken mid-insertion and restored replays the rest bit for bit, noise included.
#[test]
fn snapshot_restore_replays_bit_identically() {
    let mut sim = sim_of("l-a1", 4);
    let expert = Expert::new(&sim).unwrap();
    let start = sim.sample_start_pose();
    let plan = expert.plan(&sim, &start, &mut ChaCha8Rng::seed_from_u64(4), true);
    sim.reset(&start);
    let half = plan.commands.len() / 2;
    for cmd in &plan.commands[..half] {
        sim.step(cmd);
    }
    let snap = sim.snapshot();
    let record = |sim: &mut Sim| -> Vec<([f64; 6], [f64; 6], [f64; 6])> {
        plan.commands[half..]
            .iter()
            .map(|c| {
                let s = sim.step(c);
                (s.pose.to_ur(), s.wrench, s.truth.wrench)
            })
            .collect()
    };
    let first = record(&mut sim);
    assert!(sim.sensors().truth.seated);
    sim.restore(&snap);
    let second = record(&mut sim);
    assert_eq!(first, second);
}

#[test]
fn start_poses_follow_the_distribution_and_are_clear() {
    let mut sim = sim_of("l-a1", 6);
    let st = sim.task().start.clone();
    let target = sim.target_pose();
    for _ in 0..50 {
        let p = sim.sample_start_pose();
        let d = p.distance(&target);
        assert!(
            d >= st.distance_min - 1e-9 && d <= st.distance_max + 0.05,
            "{d}"
        );
        let pitch = p.angle_to(&target).to_degrees();
        assert!((st.pitch_min_deg - 1e-6..=st.pitch_max_deg + 1e-6).contains(&pitch));
        assert!(sim::planner::clearance(sim.geometry(), &p) > 0.002);
    }
}

fn bad_task(dir: &std::path::Path, name: &str, edit: impl Fn(String) -> String) -> String {
    let text = std::fs::read_to_string(sim::tasks_dir().join("l-a1.toml")).unwrap();
    let text = edit(text).replace("name = \"l-a1\"", &format!("name = \"{name}\""));
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    format!("{:#}", load_task(path.to_str().unwrap()).unwrap_err())
}

#[test]
fn bad_task_files_get_errors_naming_file_line_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let e = bad_task(dir.path(), "negative", |t| {
        t.replace("stem_width = 0.010", "stem_width = -0.010")
    });
    assert!(e.contains("negative.toml:"), "{e}");
    assert!(e.contains("field `part.stem_width`"), "{e}");
    assert!(e.contains("out of range"), "{e}");

    let e = bad_task(dir.path(), "larger", |t| {
        t.replace("height = 0.005\n", "height = 0.006\n")
    });
    assert!(e.contains("larger.toml:"), "{e}");
    assert!(e.contains("groove.pockets[0].height"), "{e}");
    assert!(e.contains("larger than the groove"), "{e}");

    let e = bad_task(dir.path(), "unknown", |t| {
        t.replace("[groove]\n", "[groove]\nchamfer = 0.001\n")
    });
    assert!(e.contains("unknown.toml:"), "{e}");
    assert!(e.contains("unknown field `chamfer`"), "{e}");

    let e = bad_task(dir.path(), "moved", |t| {
        t.replace("target_pose = [0.3446,", "target_pose = [0.3500,")
    });
    assert!(e.contains("field `target_pose`"), "{e}");

    // Line numbers point at the offending value.
    let e = bad_task(dir.path(), "line", |t| {
        t.replace("slot_thickness = 0.0208", "slot_thickness = 0.0300")
    });
    let text = std::fs::read_to_string(dir.path().join("line.toml")).unwrap();
    let line = text
        .lines()
        .position(|l| l.starts_with("slot_thickness"))
        .unwrap()
        + 1;
    assert!(e.contains(&format!("line.toml:{line}:")), "{e}");
}

#[test]
fn render_writes_a_png_with_both_views() {
    let (sim, demo) = demo_of("l-a1", 2);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("l-a1.png");
    let poses: Vec<Pose> = demo.samples.iter().map(|s| s.1).collect();
    sim::render::render(&sim, &[poses], &out).unwrap();
    let bytes = std::fs::read(&out).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    assert!(bytes.len() > 10_000);
}

/// The demonstrations shipped in `configs/demos` (125 Hz, `sim demos l-a1 -k 3 --seed 1
/// --decimate 4`) still parse and insert the part.
#[test]
fn shipped_demonstrations_replay_to_seated() {
    let dir = sim::tasks_dir().join("../demos");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "csv"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no demonstrations in {}", dir.display());
    for file in files {
        let samples = expert::read_csv(&file).unwrap();
        let commands = expert::resample_to_ticks(&samples);
        let mut sim = sim_of("l-a1", 1);
        let r = replay(&mut sim, &commands, 200);
        assert!(r.seated, "{}", file.display());
        assert!(under_limit(&r.max_wrench, &sim.task().max_wrench));
    }
}

#[test]
fn csv_errors_name_file_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.csv");
    std::fs::write(
        &path,
        format!(
            "{}\n0.0,0.3,0,0.1,3.14,0,0\n0.002,0.3,x,0.1,3.14,0,0\n",
            expert::CSV_HEADER
        ),
    )
    .unwrap();
    let e = expert::read_csv(&path).unwrap_err().to_string();
    assert!(e.contains("bad.csv:3:"), "{e}");
    assert!(e.contains("actual_TCP_pose_1"), "{e}");
    std::fs::write(&path, "timestamp,actual_TCP_pose_0\n").unwrap();
    let e = expert::read_csv(&path).unwrap_err().to_string();
    assert!(
        e.contains("bad.csv:1:") && e.contains("actual_TCP_pose_1"),
        "{e}"
    );
}

#[test]
fn non_finite_commands_are_ignored() {
    let mut sim = sim_of("l-a1", 1);
    let start = sim.sample_start_pose();
    sim.reset(&start);
    let mut bad = start;
    bad.position.x = f64::NAN;
    for _ in 0..10 {
        sim.step(&bad);
    }
    let s = sim.sensors();
    assert!(s.pose.distance(&start) < 1e-6);
    assert!(s.wrench.iter().all(|w| w.is_finite()));
}

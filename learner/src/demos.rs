//! Demonstration files: what a demonstrated trajectory Gamma (paper section 3.1) is read from.
//!
//! Two CSV layouts are accepted, told apart by their header:
//!
//! - the RTDE recorder layout: `timestamp,actual_TCP_pose_0,...,actual_TCP_pose_5` (s; m and a
//!   rotation vector in rad, UR base frame). Other recorded columns may be present and are
//!   ignored; the delimiter is a comma, or whitespace as UR's own `record.py` writes;
//! - a plain layout of position + quaternion: `x,y,z,qx,qy,qz,qw` (m; unit quaternion, base
//!   frame), optionally preceded by a time column `t` or `timestamp` (s). Without a time column
//!   the samples are taken as evenly spaced, 1 s apart (DMPs normalise time anyway).
//!
//! Every value is validated: not a number, NaN or infinite, a wrong number of columns, timestamps
//! that do not increase, a quaternion that is not unit norm, or a file without samples is an
//! error that names the file, the 1-based line and the column.

use shared::Pose;
use std::fmt;
use std::path::{Path, PathBuf};

/// One demonstrated trajectory: poses of the TCP in the robot base frame with their times.
#[derive(Debug, Clone, PartialEq)]
pub struct Demonstration {
    /// Where it came from (a file path, or a label for generated data); named in errors.
    pub source: String,
    /// Sample times, s, strictly increasing.
    pub times: Vec<f64>,
    pub poses: Vec<Pose>,
}

impl Demonstration {
    /// A demonstration from poses and times; checks lengths, finiteness and that times increase.
    pub fn new(
        source: impl Into<String>,
        times: Vec<f64>,
        poses: Vec<Pose>,
    ) -> Result<Self, DemoError> {
        let source = source.into();
        let err = |line: usize, column: &str, message: String| DemoError {
            file: PathBuf::from(&source),
            line: Some(line),
            column: Some(column.to_owned()),
            message,
        };
        if times.len() != poses.len() {
            return Err(DemoError {
                file: PathBuf::from(&source),
                line: None,
                column: None,
                message: format!("{} times for {} poses", times.len(), poses.len()),
            });
        }
        if poses.is_empty() {
            return Err(DemoError::whole(&source, "no samples"));
        }
        for (i, w) in times.windows(2).enumerate() {
            if !w[0].is_finite() || w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater) {
                return Err(err(
                    i + 2,
                    "time",
                    format!("time {} does not increase (previous {})", w[1], w[0]),
                ));
            }
        }
        Ok(Self {
            source,
            times,
            poses,
        })
    }

    /// Poses sampled evenly in time (1 s apart), for generated data.
    pub fn from_poses(source: impl Into<String>, poses: Vec<Pose>) -> Result<Self, DemoError> {
        let times = (0..poses.len()).map(|i| i as f64).collect();
        Self::new(source, times, poses)
    }

    pub fn len(&self) -> usize {
        self.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Duration from the first to the last sample, s.
    pub fn duration(&self) -> f64 {
        self.times.last().copied().unwrap_or(0.0) - self.times.first().copied().unwrap_or(0.0)
    }

    /// The trajectory resampled to `n >= 2` samples evenly spaced in time (linear in position,
    /// shortest-arc slerp in orientation).
    pub fn resampled(&self, n: usize) -> Vec<Pose> {
        resample(&self.times, &self.poses, n)
    }
}

/// Resamples `(times, poses)` to `n >= 2` samples evenly spaced over the same time span.
pub fn resample(times: &[f64], poses: &[Pose], n: usize) -> Vec<Pose> {
    assert!(n >= 2 && !poses.is_empty() && times.len() == poses.len());
    if poses.len() == 1 {
        return vec![poses[0]; n];
    }
    let t0 = times[0];
    let span = times[times.len() - 1] - t0;
    let mut seg = 0;
    (0..n)
        .map(|k| {
            let t = t0 + span * k as f64 / (n - 1) as f64;
            while seg + 2 < times.len() && times[seg + 1] < t {
                seg += 1;
            }
            let (ta, tb) = (times[seg], times[seg + 1]);
            let u = ((t - ta) / (tb - ta)).clamp(0.0, 1.0);
            poses[seg].interpolate(&poses[seg + 1], u)
        })
        .collect()
}

/// Why a demonstration file could not be used. Prints as `file:line: column `c`: message`.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoError {
    pub file: PathBuf,
    /// 1-based line, if the problem is on one line.
    pub line: Option<usize>,
    /// Column (header name) the problem is in.
    pub column: Option<String>,
    pub message: String,
}

impl DemoError {
    pub fn whole(file: impl AsRef<Path>, message: impl Into<String>) -> Self {
        Self {
            file: file.as_ref().to_owned(),
            line: None,
            column: None,
            message: message.into(),
        }
    }
}

impl fmt::Display for DemoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        if let Some(column) = &self.column {
            write!(f, ": column `{column}`")?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for DemoError {}

/// Which layout a header announced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// `timestamp` + `actual_TCP_pose_0..5` (rotation-vector pose).
    Rtde,
    /// `[t|timestamp,]x,y,z,qx,qy,qz,qw`.
    Quaternion,
}

const RTDE_POSE: [&str; 6] = [
    "actual_TCP_pose_0",
    "actual_TCP_pose_1",
    "actual_TCP_pose_2",
    "actual_TCP_pose_3",
    "actual_TCP_pose_4",
    "actual_TCP_pose_5",
];
const QUAT_POSE: [&str; 7] = ["x", "y", "z", "qx", "qy", "qz", "qw"];

/// Reads and validates one demonstration file (either layout).
pub fn load(path: impl AsRef<Path>) -> Result<Demonstration, DemoError> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path)
        .map_err(|e| DemoError::whole(path, format!("cannot read: {e}")))?;
    parse(&text, path)
}

/// Parses demonstration text; `file` names it in errors.
pub fn parse(text: &str, file: impl AsRef<Path>) -> Result<Demonstration, DemoError> {
    let file = file.as_ref();
    let err = |line: usize, column: Option<&str>, message: String| DemoError {
        file: file.to_owned(),
        line: Some(line),
        column: column.map(str::to_owned),
        message,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let Some((header_line, header)) = lines.next() else {
        return Err(DemoError::whole(file, "empty file (no header, no samples)"));
    };
    let comma = header.contains(',');
    let split = |l: &str| -> Vec<String> {
        if comma {
            l.split(',').map(|c| c.trim().to_owned()).collect()
        } else {
            l.split_whitespace().map(str::to_owned).collect()
        }
    };
    let names = split(header);
    let find = |n: &str| names.iter().position(|c| c == n);
    let (layout, time_col, pose_cols): (Layout, Option<usize>, Vec<usize>) = if let Some(t) =
        find("timestamp").filter(|_| find(RTDE_POSE[0]).is_some())
    {
        let cols = RTDE_POSE
            .iter()
            .map(|n| {
                find(n)
                    .ok_or_else(|| err(header_line, Some(n), "missing from the RTDE header".into()))
            })
            .collect::<Result<_, _>>()?;
        (Layout::Rtde, Some(t), cols)
    } else if find("x").is_some() {
        let cols = QUAT_POSE
            .iter()
            .map(|n| {
                find(n)
                    .ok_or_else(|| err(header_line, Some(n), "missing from the pose header".into()))
            })
            .collect::<Result<_, _>>()?;
        (
            Layout::Quaternion,
            find("t").or_else(|| find("timestamp")),
            cols,
        )
    } else {
        return Err(err(
            header_line,
            None,
            format!(
                "unknown header `{header}`: expected `timestamp,actual_TCP_pose_0..5` \
                     (RTDE recorder) or `[t,]x,y,z,qx,qy,qz,qw`"
            ),
        ));
    };

    let mut times = Vec::new();
    let mut poses = Vec::new();
    let mut prev_line = header_line;
    for (line, l) in lines {
        let cells = split(l);
        if cells.len() != names.len() {
            return Err(err(
                line,
                None,
                format!("{} columns, the header has {}", cells.len(), names.len()),
            ));
        }
        let num = |c: usize| -> Result<f64, DemoError> {
            let v: f64 = cells[c].parse().map_err(|_| {
                err(
                    line,
                    Some(&names[c]),
                    format!("`{}` is not a number", cells[c]),
                )
            })?;
            if !v.is_finite() {
                return Err(err(line, Some(&names[c]), format!("{v} is not finite")));
            }
            Ok(v)
        };
        let t = match time_col {
            Some(c) => num(c)?,
            None => times.len() as f64,
        };
        if let Some(&prev) = times.last()
            && t.partial_cmp(&prev) != Some(std::cmp::Ordering::Greater)
        {
            let name = time_col.map(|c| names[c].as_str());
            return Err(err(
                line,
                name,
                format!("time {t} does not increase (line {prev_line} has {prev})"),
            ));
        }
        let values = pose_cols
            .iter()
            .map(|&c| num(c))
            .collect::<Result<Vec<_>, _>>()?;
        let pose = match layout {
            Layout::Rtde => Pose::from_ur(values.try_into().expect("6 columns")),
            Layout::Quaternion => Pose::from_array(values.try_into().expect("7 columns")),
        }
        .map_err(|e| {
            let column = match (layout, &e) {
                (Layout::Quaternion, shared::PoseError::NotUnitQuaternion { .. }) => "qw",
                _ => names[pose_cols[0]].as_str(),
            };
            err(line, Some(column), e.to_string())
        })?;
        times.push(t);
        poses.push(pose);
        prev_line = line;
    }
    if poses.is_empty() {
        return Err(err(header_line, None, "a header but no samples".into()));
    }
    Ok(Demonstration {
        source: file.display().to_string(),
        times,
        poses,
    })
}

/// Loads demonstrations from files and directories (every `*.csv` in a directory, sorted by
/// name so the order, and with it training, is reproducible).
pub fn load_all(paths: &[PathBuf]) -> Result<Vec<Demonstration>, DemoError> {
    let mut files = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(|e| DemoError::whole(p, format!("cannot list directory: {e}")))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|x| x.eq_ignore_ascii_case("csv")))
                .collect();
            found.sort();
            if found.is_empty() {
                return Err(DemoError::whole(
                    p,
                    "directory holds no *.csv demonstrations",
                ));
            }
            files.extend(found);
        } else {
            files.push(p.clone());
        }
    }
    if files.is_empty() {
        return Err(DemoError::whole(
            "<arguments>",
            "no demonstration files given",
        ));
    }
    files.iter().map(load).collect()
}

/// Writes a demonstration in the plain layout `t,x,y,z,qx,qy,qz,qw` (temp file + rename).
pub fn save_quaternion_csv(demo: &Demonstration, path: &Path) -> std::io::Result<()> {
    let mut out = String::from("t,x,y,z,qx,qy,qz,qw\n");
    for (t, p) in demo.times.iter().zip(&demo.poses) {
        let a = p.to_array();
        out.push_str(&format!(
            "{t},{},{},{},{},{},{},{}\n",
            a[0], a[1], a[2], a[3], a[4], a[5], a[6]
        ));
    }
    write_atomic(path, out.as_bytes())
}

/// Writes `bytes` to a temporary file next to `path`, then renames it over `path`, so a reader
/// never sees a half-written file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(&tmp, path).inspect_err(|_| {
        let _ = std::fs::remove_file(&tmp);
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rtde_layout_parses() {
        let d = parse(
            "timestamp,actual_TCP_pose_0,actual_TCP_pose_1,actual_TCP_pose_2,actual_TCP_pose_3,actual_TCP_pose_4,actual_TCP_pose_5\n\
             0.0,0.1,0.2,0.3,0.0,3.1,0.0\n0.002,0.1,0.2,0.29,0.0,3.1,0.0\n",
            "a.csv",
        )
        .unwrap();
        assert_eq!(d.len(), 2);
        assert!((d.poses[1].position.z - 0.29).abs() < 1e-12);
    }

    #[test]
    fn resample_keeps_ends() {
        let poses = vec![
            Pose::from_translation(0.0, 0.0, 0.0),
            Pose::from_translation(1.0, 0.0, 0.0),
            Pose::from_translation(1.0, 2.0, 0.0),
        ];
        let r = resample(&[0.0, 1.0, 3.0], &poses, 4);
        assert!((r[3].position - poses[2].position).norm() < 1e-12);
        assert!((r[1].position - nalgebra::Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
    }
}

/// Synthetic demonstrations of an L-shaped insertion, for tests, benchmarks and examples when
/// no recorded demonstrations are at hand.
pub mod synthetic {
    use super::Demonstration;
    use nalgebra::{UnitQuaternion, Vector3};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use shared::Pose;

    /// Goal (seated) pose of the synthetic task: 0.35 m in front of the base, 0.05 m up, tool
    /// pointing down.
    pub fn goal() -> Pose {
        Pose::new(
            Vector3::new(0.35, 0.0, 0.05),
            UnitQuaternion::from_scaled_axis(Vector3::new(std::f64::consts::PI, 0.0, 0.0)),
        )
    }

    /// How much one demonstration differs from the nominal one.
    #[derive(Debug, Clone, Copy, PartialEq)]
    pub struct Variation {
        /// Uniform start offset bound, m per axis, and rad per axis.
        pub start_m: f64,
        pub start_rad: f64,
        /// Uniform offset bound of the intermediate waypoints, m (the human does not repeat
        /// exactly).
        pub waypoint_m: f64,
        /// Gaussian measurement noise per sample: m and rad (standard deviations).
        pub noise_m: f64,
        pub noise_rad: f64,
    }

    impl Default for Variation {
        fn default() -> Self {
            Self {
                start_m: 0.004,
                start_rad: 2f64.to_radians(),
                waypoint_m: 0.0005,
                noise_m: 2e-5,
                noise_rad: 0.01f64.to_radians(),
            }
        }
    }

    fn gauss(rng: &mut ChaCha8Rng) -> f64 {
        // Box-Muller; rand_distr is not a dependency.
        let u1: f64 = rng.random_range(f64::EPSILON..1.0);
        let u2: f64 = rng.random_range(0.0..1.0);
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    fn min_jerk(u: f64) -> f64 {
        u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
    }

    /// One demonstration at `rate_hz`: approach with the part tilted, tilt the corner into the
    /// groove, rotate upright while entering, push down to the seated pose (`goal`). Each of the
    /// four segments is a minimum-jerk motion (at rest at every waypoint, as a human pausing).
    pub fn l_insertion(
        seed: u64,
        variation: &Variation,
        goal: &Pose,
        rate_hz: f64,
    ) -> Demonstration {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut u = |b: f64| {
            if b > 0.0 {
                rng.random_range(-b..b)
            } else {
                0.0
            }
        };
        let tilt = |pitch_deg: f64, yaw_deg: f64| {
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, pitch_deg.to_radians(), 0.0))
                * UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, yaw_deg.to_radians()))
                * goal.orientation
        };
        let at = |dx: f64, dy: f64, dz: f64, q: UnitQuaternion<f64>| {
            Pose::new(goal.position + Vector3::new(dx, dy, dz), q)
        };
        let v = variation;
        let start_rot = UnitQuaternion::from_scaled_axis(Vector3::new(
            u(v.start_rad),
            u(v.start_rad),
            u(v.start_rad),
        ));
        let start = at(
            -0.030 + u(v.start_m),
            0.006 + u(v.start_m),
            0.045 + u(v.start_m),
            start_rot * tilt(25.0, 10.0),
        );
        let w = v.waypoint_m;
        let waypoints = [
            start,
            at(-0.010 + u(w), u(w), 0.014 + u(w), tilt(25.0, 0.0)),
            at(-0.005 + u(w), u(w), 0.007 + u(w), tilt(25.0, 0.0)),
            at(u(w) * 0.2, u(w) * 0.2, 0.004 + u(w), tilt(0.0, 0.0)),
            *goal,
        ];
        let durations = [2.0, 1.0, 1.5, 1.0];
        let mut times = Vec::new();
        let mut poses = Vec::new();
        let mut t0 = 0.0;
        let mut noise_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
        for (seg, &dur) in durations.iter().enumerate() {
            let n = (dur * rate_hz).round() as usize;
            let first = if seg == 0 { 0 } else { 1 };
            for k in first..=n {
                let p =
                    waypoints[seg].interpolate(&waypoints[seg + 1], min_jerk(k as f64 / n as f64));
                let dp = Vector3::from_fn(|_, _| gauss(&mut noise_rng) * v.noise_m);
                let dr = Vector3::from_fn(|_, _| gauss(&mut noise_rng) * v.noise_rad);
                times.push(t0 + k as f64 / rate_hz);
                poses.push(Pose::new(
                    p.position + dp,
                    UnitQuaternion::from_scaled_axis(dr) * p.orientation,
                ));
            }
            t0 += n as f64 / rate_hz;
        }
        Demonstration::new(format!("synthetic-l-insertion-{seed}"), times, poses)
            .expect("generated times increase")
    }

    /// `k` demonstrations with seeds `seed, seed + 1, ...`.
    pub fn l_insertion_set(
        k: usize,
        seed: u64,
        variation: &Variation,
        rate_hz: f64,
    ) -> Vec<Demonstration> {
        (0..k as u64)
            .map(|i| l_insertion(seed + i, variation, &goal(), rate_hz))
            .collect()
    }
}

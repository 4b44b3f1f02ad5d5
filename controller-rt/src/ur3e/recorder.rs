//! Recording of hand-guided demonstrations (freedrive / teach mode on the pendant): the TCP pose
//! of every 500 Hz RTDE package, in the layout of UR's RTDE recorder
//! (`timestamp,actual_TCP_pose_0..5`, rotation-vector poses in the base frame), which
//! `learner::demos::load` and `learner traj fit` read.

use super::rtde_client::{RtdeClient, RtdeClientError};
use std::net::SocketAddr;
use std::time::{Duration, Instant};

/// The CSV header.
pub const HEADER: &str = "timestamp,actual_TCP_pose_0,actual_TCP_pose_1,actual_TCP_pose_2,\
actual_TCP_pose_3,actual_TCP_pose_4,actual_TCP_pose_5";

/// One sample: controller time (s) and `actual_TCP_pose` (m, rotation vector).
pub type Sample = (f64, [f64; 6]);

/// Records from the RTDE interface at `addr` (receive-only: no input registers are taken) until
/// `stop()` returns true or `seconds` have passed. Samples whose controller time does not increase are
/// dropped (the layout needs strictly increasing time).
pub fn record(
    addr: SocketAddr,
    seconds: Option<f64>,
    stop: impl Fn() -> bool,
) -> Result<Vec<Sample>, RtdeClientError> {
    let mut c = RtdeClient::connect_receive_only(addr, Duration::from_secs(1))?;
    let t0 = Instant::now();
    let limit = seconds.map(Duration::from_secs_f64);
    let mut out: Vec<Sample> = Vec::with_capacity(500 * 60);
    while !stop() && limit.is_none_or(|l| t0.elapsed() < l) {
        let s = c.next_state()?;
        if out.last().is_none_or(|(t, _)| s.timestamp > *t) {
            out.push((s.timestamp, s.tcp_pose));
        }
    }
    Ok(out)
}

/// The samples as CSV text (header + one line per sample; full f64 precision).
pub fn to_csv(samples: &[Sample]) -> String {
    let mut s = String::with_capacity(64 + samples.len() * 140);
    s.push_str(HEADER);
    s.push('\n');
    for (t, p) in samples {
        s.push_str(&format!(
            "{t},{},{},{},{},{},{}\n",
            p[0], p[1], p[2], p[3], p[4], p[5]
        ));
    }
    s
}

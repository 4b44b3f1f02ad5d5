//! PNG of a task: side view (x-z) and top view (x-y) of the fixture, the seated part, and TCP
//! trajectories with the part outline drawn along them.

use crate::cell::Sim;
use shared::Pose;
use std::path::Path;

pub fn render(_sim: &Sim, _trajectories: &[Vec<Pose>], _out: &Path) -> anyhow::Result<()> {
    anyhow::bail!("render: not implemented yet")
}

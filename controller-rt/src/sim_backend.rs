//! The in-process simulator backend (crate `sim`): host-paced. In lockstep the loop calls it as
//! fast as it can; in real time the loop sleeps to its deadlines between calls. The simulator
//! advances one control period in `write_command`.

use crate::robot::{Pacing, Robot, RobotError, RobotState};
use shared::Pose;
use shared::messages::FaultCode;

/// A [`Robot`] over [`sim::Sim`].
pub struct SimRobot {
    sim: sim::Sim,
}

impl SimRobot {
    /// Builds the simulator of `task` (a name under `configs/tasks/` or a path) with `seed`; the
    /// arm rests at the simulator's initial pose, 50 mm above the target, until a reset.
    ///
    /// One start pose is drawn and not used: the random stream (start poses and sensor noise
    /// share it) then stands exactly where it stands in the learner's in-process environment
    /// just before its first reset with the same seed. A learner whose first reset sends that
    /// seed's first start pose therefore sees the same sensor noise through the daemon as
    /// in-process, and its first lockstep episode is bit-identical (the daemon does not tick
    /// the simulator outside episodes; see `daemon`).
    pub fn new(task: &str, seed: u64) -> anyhow::Result<Self> {
        let cfg = sim::load_task(task)?;
        let mut sim = sim::Sim::new(&cfg, seed)?;
        let _aligns_the_stream = sim.sample_start_pose();
        Ok(Self { sim })
    }

    pub fn from_sim(sim: sim::Sim) -> Self {
        Self { sim }
    }

    pub fn sim(&self) -> &sim::Sim {
        &self.sim
    }
    pub fn sim_mut(&mut self) -> &mut sim::Sim {
        &mut self.sim
    }
}

impl Robot for SimRobot {
    fn pacing(&self) -> Pacing {
        Pacing::Host
    }
    fn wait_for_cycle(&mut self) -> Result<(), RobotError> {
        Ok(())
    }
    fn read_state(&mut self) -> Result<RobotState, RobotError> {
        let s = self.sim.sensors();
        Ok(RobotState {
            time_s: s.time_s,
            pose: s.pose,
            twist: s.twist,
            wrench: s.wrench,
            contact: s.contact,
            robot_fault: FaultCode::None,
        })
    }
    fn write_command(&mut self, target: &Pose) -> Result<(), RobotError> {
        self.sim.step(target);
        Ok(())
    }
    fn zero_sensor(&mut self) -> Result<(), RobotError> {
        self.sim.zero_sensor();
        Ok(())
    }
    fn teleport(&mut self, pose: &Pose) -> Result<bool, RobotError> {
        self.sim.reset(pose);
        Ok(true)
    }
    fn task_name(&self) -> Option<&str> {
        Some(&self.sim.task().name)
    }
}

//! The simulated cell: a kinematic flange driven by the [`Servo`] model, a compliant 6-axis wrist
//! (a force-based motor joint) holding the part, and the fixture as static colliders.
//!
//! The rapier world is the fixture frame (the base frame shifted to `groove.origin`), so the
//! physics works with millimetre-sized numbers near the contact, not with 0.35 m offsets.

use crate::geometry::{TaskGeometry, from_rpose, from_rvec, to_rpose};
use crate::sensor::FtSensor;
use crate::servo::Servo;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;
use shared::config::{StartDistribution, TaskConfig};
use shared::{CONTROL_PERIOD_S, Pose};

const GRAVITY: f64 = 9.81;

/// What the robot and its sensor report each 2 ms tick.
#[derive(Clone, Debug)]
pub struct Sensors {
    /// Time since the simulator was created or reset, s.
    pub time_s: f64,
    /// Measured TCP pose, base frame (the flange's joint-encoder pose with the nominal tool
    /// offset, as RTDE's `actual_TCP_pose`; the part itself may deflect in the wrist).
    pub pose: Pose,
    /// Measured TCP twist, base frame (m/s, rad/s).
    pub twist: [f64; 6],
    /// Wrench the environment applies to the tool at the TCP, base frame (N, Nm): payload
    /// compensated, zeroed, filtered and noisy as the task's sensor section configures.
    pub wrench: [f64; 6],
    /// Whether the part touches the fixture (true contact force above the sensor's threshold).
    pub contact: bool,
    /// Exact values, for tests and rewards.
    pub truth: GroundTruth,
}

/// Exact quantities the real cell could not measure.
#[derive(Clone, Debug)]
pub struct GroundTruth {
    /// How far the part's reference point is below the fixture's top surface, m (0 above it).
    pub insertion_depth: f64,
    /// Deepest penetration of any part/fixture contact this tick, m (>= 0).
    pub max_penetration: f64,
    /// The part is in the groove: every foot in its pocket, and the part's own pose within the
    /// task's success tolerances of the target.
    pub seated: bool,
    /// Contact wrench on the part at the TCP, base frame (N, Nm), no noise or filter.
    pub wrench: [f64; 6],
}

/// The whole state of the simulation: restoring it replays the same future bit for bit.
#[derive(Clone)]
pub struct Snapshot {
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    ccd: CCDSolver,
    servo: Servo,
    sensor: FtSensor,
    rng: ChaCha8Rng,
    sensors: Sensors,
    ticks: u64,
}

/// The simulated insertion cell of one task.
pub struct Sim {
    task: TaskConfig,
    geometry: TaskGeometry,
    params: IntegrationParameters,
    gravity: rapier3d::math::Vector,
    pipeline: PhysicsPipeline,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    ccd: CCDSolver,
    flange: RigidBodyHandle,
    part: RigidBodyHandle,
    part_colliders: Vec<ColliderHandle>,
    servo: Servo,
    sensor: FtSensor,
    rng: ChaCha8Rng,
    sensors: Sensors,
    ticks: u64,
    part_mass: f64,
}

impl Sim {
    /// Builds the cell of `task` with its randomness seeded by `seed`; the TCP starts at rest
    /// 50 mm above the target.
    ///
    /// The geometry is built as given (sizes must be positive); whether the part fits its groove
    /// is [`crate::load_task`]'s check, so tests can build parts that do not fit.
    pub fn new(task: &TaskConfig, seed: u64) -> anyhow::Result<Sim> {
        let geometry = TaskGeometry::new(task)?;
        let c = &task.contact;
        let mut params = IntegrationParameters {
            dt: CONTROL_PERIOD_S,
            num_solver_iterations: c.substeps.max(1) as usize,
            // Recycling keeps last step's contact points while bodies move little; at a 1 mm
            // hole entrance the stale points jam the part (notes/crates.md).
            contact_recycling: false,
            length_unit: 1.0,
            normalized_allowed_linear_error: c.allowed_penetration,
            normalized_prediction_distance: c.prediction_distance,
            normalized_max_corrective_velocity: c.max_corrective_velocity,
            ..IntegrationParameters::default()
        };
        let soft = SpringCoefficients::new(c.natural_frequency_hz, c.damping_ratio);
        params.contact_softness = soft;
        params.static_contact_softness = soft;

        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        let mut impulse_joints = ImpulseJointSet::new();

        // Fixture: static colliders, no contact skin (a skin would eat the clearance).
        for piece in &geometry.fixture {
            let (pose, shape) = piece.shape();
            colliders.insert(
                ColliderBuilder::new(shape)
                    .position(pose)
                    .friction(task.groove.friction)
                    .contact_skin(0.0)
                    .build(),
            );
        }

        let start = geometry.to_fixture(&Pose::new(
            geometry.seated.position + Vector3::new(0.0, 0.0, 0.05),
            geometry.seated.orientation,
        ));
        let flange = bodies.insert(
            RigidBodyBuilder::kinematic_position_based()
                .pose(to_rpose(&start))
                .build(),
        );
        let part = bodies.insert(
            RigidBodyBuilder::dynamic()
                .pose(to_rpose(&start))
                .can_sleep(false)
                .build(),
        );
        let density = task.part.mass / geometry.part_volume;
        let mut part_colliders = Vec::new();
        for piece in &geometry.part {
            let (pose, shape) = piece.shape();
            part_colliders.push(
                colliders.insert_with_parent(
                    ColliderBuilder::new(shape)
                        .position(pose)
                        .density(density)
                        .friction(task.part.friction)
                        .contact_skin(0.0)
                        .build(),
                    part,
                    &mut bodies,
                ),
            );
        }

        // The wrist: all six axes free, each held by a force-based spring-damper motor (absolute
        // N/m and Nm/rad, not scaled by mass). The solver treats the motor implicitly, so a stiff
        // wrist is stable where an explicit spring force at 500 Hz would not be.
        let w = &task.wrist;
        let mut joint = GenericJointBuilder::new(JointAxesMask::empty()).contacts_enabled(false);
        for (axis, k, d) in [
            (JointAxis::LinX, w.linear_stiffness, w.linear_damping),
            (JointAxis::LinY, w.linear_stiffness, w.linear_damping),
            (JointAxis::LinZ, w.linear_stiffness, w.linear_damping),
            (JointAxis::AngX, w.angular_stiffness, w.angular_damping),
            (JointAxis::AngY, w.angular_stiffness, w.angular_damping),
            (JointAxis::AngZ, w.angular_stiffness, w.angular_damping),
        ] {
            joint = joint
                .motor_model(axis, MotorModel::ForceBased)
                .motor_position(axis, 0.0, k, d);
        }
        impulse_joints.insert(flange, part, joint.build(), true);

        let part_mass = bodies[part].mass();
        let servo = Servo::new(&task.servo, geometry.to_base(&start));
        let sensors = Sensors {
            time_s: 0.0,
            pose: geometry.to_base(&start),
            twist: [0.0; 6],
            wrench: [0.0; 6],
            contact: false,
            truth: GroundTruth {
                insertion_depth: 0.0,
                max_penetration: 0.0,
                seated: false,
                wrench: [0.0; 6],
            },
        };
        let mut sim = Sim {
            task: task.clone(),
            params,
            gravity: rapier3d::math::Vector::new(0.0, 0.0, -GRAVITY),
            pipeline: PhysicsPipeline::new(),
            bodies,
            colliders,
            impulse_joints,
            multibody_joints: MultibodyJointSet::new(),
            soft_bodies: SoftBodySet::new(),
            islands: IslandManager::new(),
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
            ccd: CCDSolver::new(),
            flange,
            part,
            part_colliders,
            servo,
            sensor: FtSensor::new(&task.sensor),
            rng: ChaCha8Rng::seed_from_u64(seed),
            sensors,
            ticks: 0,
            part_mass,
            geometry,
        };
        let start_base = sim.geometry.to_base(&start);
        sim.reset(&start_base);
        Ok(sim)
    }

    pub fn task(&self) -> &TaskConfig {
        &self.task
    }

    /// The geometry the scene was built from (fixture and part pieces, seated pose).
    pub fn geometry(&self) -> &TaskGeometry {
        &self.geometry
    }

    /// TCP pose when the part is seated (from the task config).
    pub fn target_pose(&self) -> Pose {
        self.geometry.seated
    }

    /// Teleports flange, wrist and part to `tcp_pose` (base frame) at rest, clears the servo
    /// state, zeroes the F/T sensor. The clock restarts at 0. The random stream goes on (a reset
    /// does not reseed), so successive episodes see different noise.
    pub fn reset(&mut self, tcp_pose: &Pose) {
        let fixture_pose = self.geometry.to_fixture(tcp_pose);
        let rp = to_rpose(&fixture_pose);
        // The part hangs in the wrist: start it at its static sag so the reading starts settled.
        let sag = Vector3::new(
            0.0,
            0.0,
            -self.part_mass * GRAVITY / self.task.wrist.linear_stiffness,
        );
        let part_pose = Pose::new(fixture_pose.position + sag, fixture_pose.orientation);
        {
            let f = &mut self.bodies[self.flange];
            f.set_position(rp, true);
            f.set_next_kinematic_position(rp);
            f.set_linvel(rapier3d::math::Vector::ZERO, true);
            f.set_angvel(rapier3d::math::Vector::ZERO, true);
        }
        {
            let p = &mut self.bodies[self.part];
            p.set_position(to_rpose(&part_pose), true);
            p.set_linvel(rapier3d::math::Vector::ZERO, true);
            p.set_angvel(rapier3d::math::Vector::ZERO, true);
        }
        self.servo.reset(*tcp_pose);
        // The collision state is kept (replacing the island manager or the phases would orphan
        // the bodies): the next step recomputes every contact from the new poses, since contact
        // recycling is off.
        self.ticks = 0;
        self.sensor.reset_filter();
        self.measure();
        self.zero_sensor();
        self.sensors.wrench = [0.0; 6];
    }

    /// Advances one 2 ms control tick with `command` as the servo target (TCP pose, base frame).
    /// A command with a non-finite component is ignored (the servo holds its pose), as a robot
    /// controller rejects it, so a NaN cannot poison the physics state.
    pub fn step(&mut self, command: &Pose) -> &Sensors {
        let finite = command.position.iter().all(|v| v.is_finite())
            && command.orientation.coords.iter().all(|v| v.is_finite());
        let command = if finite { *command } else { self.servo.pose };
        let tcp = *self.servo.update(&command);
        let next = to_rpose(&self.geometry.to_fixture(&tcp));
        self.bodies[self.flange].set_next_kinematic_position(next);
        self.pipeline.step(
            self.gravity,
            &self.params,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut self.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
        self.ticks += 1;
        self.measure();
        &self.sensors
    }

    pub fn sensors(&self) -> &Sensors {
        &self.sensors
    }

    /// Sets the F/T sensor's zero to its current reading (UR's `zero_ftsensor()`).
    pub fn zero_sensor(&mut self) {
        self.sensor.zero();
    }

    /// The whole state, random generator included.
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            bodies: self.bodies.clone(),
            colliders: self.colliders.clone(),
            impulse_joints: self.impulse_joints.clone(),
            multibody_joints: self.multibody_joints.clone(),
            islands: self.islands.clone(),
            broad_phase: self.broad_phase.clone(),
            narrow_phase: self.narrow_phase.clone(),
            ccd: self.ccd.clone(),
            servo: self.servo.clone(),
            sensor: self.sensor.clone(),
            rng: self.rng.clone(),
            sensors: self.sensors.clone(),
            ticks: self.ticks,
        }
    }

    /// Restores a [`Snapshot`] of this simulator (of the same task).
    pub fn restore(&mut self, s: &Snapshot) {
        self.bodies = s.bodies.clone();
        self.colliders = s.colliders.clone();
        self.impulse_joints = s.impulse_joints.clone();
        self.multibody_joints = s.multibody_joints.clone();
        self.islands = s.islands.clone();
        self.broad_phase = s.broad_phase.clone();
        self.narrow_phase = s.narrow_phase.clone();
        self.ccd = s.ccd.clone();
        self.servo = s.servo.clone();
        self.sensor = s.sensor.clone();
        self.rng = s.rng.clone();
        self.sensors = s.sensors.clone();
        self.ticks = s.ticks;
        // The pipeline only holds scratch buffers; a fresh one makes the replay independent of
        // whatever ran in between.
        self.pipeline = PhysicsPipeline::new();
    }

    /// A random start pose from the task's start distribution: at `distance_min..distance_max`
    /// from the target along a direction in the cone around `approach_direction`, pitched by
    /// `pitch_min_deg..pitch_max_deg` about the base y axis (toe down, the side the groove's lip
    /// needs). Draws that would put the part in the fixture are redrawn; after 200 draws the last
    /// one is raised until it is clear by 2 mm.
    pub fn sample_start_pose(&mut self) -> Pose {
        let st = self.task.start.clone();
        self.sample_start_pose_from(&st)
    }

    /// [`Sim::sample_start_pose`] from `st` instead of the task's distribution (a narrower
    /// one, e.g. one start-pose group), with the same random stream.
    pub fn sample_start_pose_from(&mut self, st: &StartDistribution) -> Pose {
        use rand::Rng;
        let target = self.geometry.seated;
        let axis = Vector3::from(st.approach_direction).normalize();
        // Two vectors orthogonal to the approach axis.
        let helper = if axis.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let u = axis.cross(&helper).normalize();
        let v = axis.cross(&u);
        let mut candidate = target;
        for _ in 0..200 {
            let dist = self.rng.random_range(st.distance_min..=st.distance_max);
            let cone = st.cone_half_angle_deg.to_radians();
            // Uniform over the spherical cap.
            let cos_a = 1.0 - self.rng.random::<f64>() * (1.0 - cone.cos());
            let sin_a = (1.0 - cos_a * cos_a).max(0.0).sqrt();
            let phi = self.rng.random::<f64>() * std::f64::consts::TAU;
            let dir = axis * cos_a + (u * phi.cos() + v * phi.sin()) * sin_a;
            let pitch = self
                .rng
                .random_range(st.pitch_min_deg..=st.pitch_max_deg)
                .to_radians();
            let rot = nalgebra::UnitQuaternion::from_scaled_axis(Vector3::y() * pitch);
            candidate = Pose::new(target.position + dir * dist, rot * target.orientation);
            if crate::planner::clearance(&self.geometry, &candidate) > 0.002 {
                return candidate;
            }
        }
        while crate::planner::clearance(&self.geometry, &candidate) < 0.002 {
            candidate.position.z += 0.001;
        }
        candidate
    }

    /// Control ticks since the last reset.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// The part's true pose (TCP frame of the part body), base frame.
    pub fn part_pose(&self) -> Pose {
        self.geometry
            .to_base(&from_rpose(self.bodies[self.part].position()))
    }

    /// Reads the state after a physics step into [`Sensors`].
    fn measure(&mut self) {
        let dt = CONTROL_PERIOD_S;
        let flange = &self.bodies[self.flange];
        let part = &self.bodies[self.part];
        let pf = from_rpose(flange.position());
        let pp = from_rpose(part.position());
        let w = &self.task.wrist;

        // Wrist spring-damper force on the part, at the TCP, from its deflection (what a strain
        // gauge F/T sensor measures).
        let dx = pf.position - pp.position;
        let dv = from_rvec(flange.linvel()) - from_rvec(part.linvel());
        let drot = shared::pose::rotation_vector(&(pf.orientation * pp.orientation.inverse()));
        let dw = from_rvec(flange.angvel()) - from_rvec(part.angvel());
        let f_spring = dx * w.linear_stiffness + dv * w.linear_damping;
        let t_spring = drot * w.angular_stiffness + dw * w.angular_damping;
        // Payload compensation (UR's payload setting): the reading is the environment's wrench,
        // quasi-statically -(spring + gravity), torques about the TCP.
        let g = Vector3::new(0.0, 0.0, -GRAVITY * self.part_mass);
        let com = pp.orientation * self.geometry.part_com;
        let f_env = -f_spring - g;
        let t_env = -t_spring - com.cross(&g);
        let measured = [f_env.x, f_env.y, f_env.z, t_env.x, t_env.y, t_env.z];

        // Ground truth: contact impulses on the part's colliders this step.
        let mut f = Vector3::zeros();
        let mut t = Vector3::zeros();
        let mut max_pen: f64 = 0.0;
        for &ch in &self.part_colliders {
            for pair in self.narrow_phase.contact_pairs_with(ch) {
                let part_first = pair.collider1 == ch;
                let other = if part_first {
                    pair.collider2
                } else {
                    pair.collider1
                };
                if self.part_colliders.contains(&other) {
                    continue;
                }
                let c1 = match self.colliders.get(pair.collider1) {
                    Some(c) => *c.position(),
                    None => continue,
                };
                for m in pair.manifolds() {
                    let n = from_rvec(m.data.normal);
                    for pt in &m.points {
                        if pt.dist < 0.0 {
                            max_pen = max_pen.max(-pt.dist);
                        }
                        let imp = pt.data.impulse;
                        if imp == 0.0 {
                            continue;
                        }
                        // The impulse pushes collider 1 along -normal.
                        let sign = if part_first { -1.0 } else { 1.0 };
                        let force = n * (sign * imp / dt);
                        let world = from_rvec(c1.transform_point(pt.local_p1));
                        f += force;
                        t += (world - pp.position).cross(&force);
                    }
                }
            }
        }
        let truth_wrench = [f.x, f.y, f.z, t.x, t.y, t.z];
        let wrench = self.sensor.sample(&measured, &mut self.rng);

        let tcp = self.servo.pose;
        let part_base = self.geometry.to_base(&pp);
        let target = self.geometry.seated;
        let s = &self.task.success;
        let seated = part_base.distance(&target) < s.position_tolerance
            && part_base.angle_to(&target) < s.orientation_tolerance_deg.to_radians()
            && self.geometry.toes_in_pockets(&part_base);
        self.sensors = Sensors {
            time_s: self.ticks as f64 * dt,
            pose: tcp,
            twist: self.servo.twist,
            wrench,
            contact: f.norm() > self.task.sensor.contact_threshold,
            truth: GroundTruth {
                insertion_depth: (-pp.position.z).max(0.0),
                max_penetration: max_pen,
                seated,
                wrench: truth_wrench,
            },
        };
    }
}

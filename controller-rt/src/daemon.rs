//! The loop of the `controller-rt` daemon, top to bottom: one thread owns the robot, the
//! controller and the iceoryx2 endpoint (its ports are `!Send`) and runs in one of three modes:
//!
//! - **real time** (an episode started with `lockstep = 0`, any state of a robot-paced
//!   backend, or a reset move in progress): sleep to the next absolute deadline, serve
//!   commands, take actions, tick, publish the state every tick and the observation (+ event)
//!   every 25 ticks; overruns skip whole periods;
//! - **lockstep** (an episode started with `lockstep = 1`, host-paced backends only): wait for
//!   an action event (1 ms slices, serving commands in between), then run 25 ticks as fast as
//!   possible, publishing the state every tick, then the observation (+ event). The robot does
//!   not advance between actions; an action gap longer than `stale_action_ms` of wall-clock
//!   time is still a stale hold (counted) so a dead learner is visible in the status;
//! - **idle, host-paced** (no episode on the simulator): serve commands and publish the state
//!   every millisecond, but do not tick. Simulated time passes only inside episodes, so what a
//!   lockstep learner sees does not depend on how long it took between episodes (a run through
//!   the daemon is reproducible), and the first episode after start is bit-identical to the
//!   learner's in-process environment with the same seed. Actions that arrive are dropped and
//!   counted.
//!
//! Every `StartEpisode` that is answered `Ok` is followed, before the reply leaves, by the
//! episode's first observation (action_seq 0, empty wrench history): a lockstep learner gets
//! its initial state without a tick, as in-process. A lockstep `StartEpisode` on a robot-paced
//! backend is answered `InvalidArgument` (and logged).
//!
//! The thread bumps a heartbeat every iteration; the daemon's main thread pings the systemd
//! watchdog only while the heartbeat moves.

use crate::controller::Controller;
use crate::ipc::{DaemonInfo, Endpoint};
use crate::robot::{Pacing, Robot};
use crate::rt::{self, Pacer};
use shared::config::{BackendKind, ControllerConfig};
use shared::messages::{
    CommandKind, CommandRequest, CommandResponse, FaultCode, LoopStats, ReplyCode, SupervisorState,
};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

/// State shared between the control thread and the daemon's main thread.
#[derive(Debug, Default)]
pub struct LoopShared {
    /// Set by the signal handler (or a test) to end the loop.
    pub shutdown: AtomicBool,
    /// Incremented by the control thread every loop iteration.
    pub heartbeat: AtomicU64,
    /// Set once the loop ran its first tick (sd_notify READY).
    pub ready: AtomicBool,
}

/// Loop-level statistics the controller itself does not know about.
#[derive(Debug, Default, Clone, Copy)]
pub struct LoopCounters {
    pub publish_failures: u64,
    pub backend_errors: u64,
}

fn stats(c: &Controller, pacer: &Pacer) -> LoopStats {
    let mut s = LoopStats {
        ticks: c.tick_count(),
        rejected_actions: c.counters().rejected_actions,
        stale_holds: c.counters().stale_holds,
        ..LoopStats::default()
    };
    pacer.fill(&mut s);
    s
}

fn respond(
    c: &mut Controller,
    robot: &mut dyn Robot,
    pacer: &Pacer,
    req: &CommandRequest,
) -> CommandResponse {
    let mut r = c.command(req, robot);
    r.stats = stats(c, pacer);
    r
}

/// Serves pending commands and info requests; a started episode's first observation is
/// published before the reply (see the module docs).
fn serve(
    ep: &Endpoint,
    info: &DaemonInfo,
    c: &mut Controller,
    robot: &mut dyn Robot,
    pacer: &Pacer,
    counters: &mut LoopCounters,
) {
    ep.serve_info(info);
    ep.serve_commands(|req| {
        let r = respond(c, robot, pacer, req);
        let start = req.kind == CommandKind::StartEpisode.code();
        if start && r.reply == ReplyCode::Ok.code() {
            if !ep.publish_observation(&c.take_observation()) {
                counters.publish_failures += 1;
            }
        } else if start && req.lockstep == 1 && !info.lockstep_capable() {
            eprintln!(
                "controller-rt: refused a lockstep episode: backend `{}` is paced by the robot's \
                 500 Hz packets (start the episode in real time)",
                info.backend()
            );
        }
        r
    });
}

/// Runs the control loop until `shared.shutdown` is set; on the way out the episode is stopped
/// and the arm held (one last hold command is sent).
pub fn run_loop(
    cfg: &ControllerConfig,
    robot: &mut dyn Robot,
    shared: &Arc<LoopShared>,
) -> anyhow::Result<LoopCounters> {
    for w in rt::apply_realtime(&cfg.realtime) {
        eprintln!("controller-rt: warning: {w}");
    }
    let ep = Endpoint::create(&cfg.instance)?;
    let mut c = Controller::new(cfg);
    c.attach(robot)?;
    let mut pacer = Pacer::new(cfg.realtime.period_s);
    let mut counters = LoopCounters::default();
    let ticks_per_obs = shared::TICKS_PER_ACTION as u64;
    let stale_ns = (cfg.safety.stale_action_ms * 1e6) as u64;
    let mut last_action_ns = rt::monotonic_ns();
    // The pacer's deadlines are stale after any stretch without wall-clock ticks.
    let mut unpaced = false;
    let host_paced = robot.pacing() == Pacing::Host;
    let backend = match cfg.backend {
        BackendKind::Sim => "sim",
        BackendKind::Ur3e => "ur3e",
    };
    let info = DaemonInfo::new(
        backend,
        !host_paced,
        robot.task_name(),
        if host_paced { cfg.seed } else { 0 },
    );
    eprintln!(
        "controller-rt: loop running (instance `{}`, backend {backend}{}, period {} ms)",
        cfg.instance,
        info.task()
            .map(|t| format!(", task {t}"))
            .unwrap_or_default(),
        cfg.realtime.period_s * 1e3
    );

    while !shared.shutdown.load(Ordering::Relaxed) {
        shared.heartbeat.fetch_add(1, Ordering::Relaxed);
        if c.lockstep() {
            unpaced = true;
            serve(&ep, &info, &mut c, robot, &pacer, &mut counters);
            if !c.lockstep() {
                continue;
            }
            let mut got = false;
            while let Some(a) = ep.next_action() {
                got = true;
                last_action_ns = rt::monotonic_ns();
                let _ = c.submit_action(&a);
                for _ in 0..ticks_per_obs {
                    let t = pacer.start_unpaced();
                    let r = c.tick(robot);
                    if !ep.publish_state(&c.controller_state(t)) {
                        counters.publish_failures += 1;
                    }
                    pacer.end(false);
                    match r {
                        Ok(r) if r.fault.is_some() => break,
                        Ok(_) => {}
                        Err(e) => {
                            counters.backend_errors += 1;
                            eprintln!("controller-rt: backend error: {e}");
                            break;
                        }
                    }
                }
                let o = c.take_observation();
                if !ep.publish_observation(&o) {
                    counters.publish_failures += 1;
                }
                shared.ready.store(true, Ordering::Relaxed);
                if !c.lockstep() {
                    break;
                }
            }
            if !got {
                if rt::monotonic_ns().saturating_sub(last_action_ns) > stale_ns {
                    c.hold_stale();
                }
                ep.wait_action_event(Duration::from_millis(1));
                // The robot does not move between lockstep actions, but the state service is a
                // "latest value": keep it fresh for subscribers that joined since the last tick.
                if !ep.publish_state(&c.controller_state(rt::monotonic_ns())) {
                    counters.publish_failures += 1;
                }
            }
        } else if host_paced && !c.episode_active() && c.state() != SupervisorState::Resetting {
            unpaced = true;
            serve(&ep, &info, &mut c, robot, &pacer, &mut counters);
            if c.episode_active() {
                // An episode just started: its first action (the learner may send it as soon as
                // it has the reply) belongs to the episode's own mode, not to this one.
                last_action_ns = rt::monotonic_ns();
                continue;
            }
            while let Some(a) = ep.next_action() {
                // No episode runs: the controller drops it and counts it.
                let _ = c.submit_action(&a);
            }
            if !ep.publish_state(&c.controller_state(rt::monotonic_ns())) {
                counters.publish_failures += 1;
            }
            shared.ready.store(true, Ordering::Relaxed);
            ep.wait_action_event(Duration::from_millis(1));
        } else {
            if unpaced {
                pacer.rearm();
                unpaced = false;
            }
            // A robot whose clock paces the loop blocks in `wait_for_cycle` inside the tick;
            // only a host-paced backend sleeps to our own deadlines.
            let t = if host_paced {
                pacer.wait()
            } else {
                pacer.start_unpaced()
            };
            serve(&ep, &info, &mut c, robot, &pacer, &mut counters);
            if c.lockstep() {
                // A lockstep episode just started: no wall-clock tick any more, and its first
                // action is answered by the lockstep branch.
                last_action_ns = rt::monotonic_ns();
                continue;
            }
            ep.drain_action_events();
            while let Some(a) = ep.next_action() {
                last_action_ns = t;
                let _ = c.submit_action(&a);
            }
            if let Err(e) = c.tick(robot) {
                counters.backend_errors += 1;
                if counters.backend_errors < 10 || counters.backend_errors.is_power_of_two() {
                    eprintln!("controller-rt: backend error: {e}");
                }
            }
            if !ep.publish_state(&c.controller_state(t)) {
                counters.publish_failures += 1;
            }
            if c.tick_count().is_multiple_of(ticks_per_obs)
                && !ep.publish_observation(&c.take_observation())
            {
                counters.publish_failures += 1;
            }
            let skipped = pacer.end(host_paced);
            if skipped > 0 {
                c.add_skipped_ticks(skipped);
            }
            shared.ready.store(true, Ordering::Relaxed);
        }
    }

    // Shutdown: end the episode, hold where the arm is, send that hold once more.
    c.stop_episode();
    let _ = c.tick(robot);
    if c.fault() != FaultCode::None {
        eprintln!("controller-rt: last fault: {}", c.fault());
    }
    let s = stats(&c, &pacer);
    eprintln!(
        "controller-rt: stopped after {} ticks (overruns {}, skipped {}, rejected actions {}, stale holds {}, compute p50/p99/p99.9/max {:?} ns, lateness {:?} ns)",
        s.ticks,
        s.overruns,
        s.skipped_cycles,
        s.rejected_actions,
        s.stale_holds,
        s.compute_ns,
        s.lateness_ns
    );
    Ok(counters)
}

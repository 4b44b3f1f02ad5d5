//! The loop of the `controller-rt` daemon, top to bottom: one thread owns the robot, the
//! controller and the iceoryx2 endpoint (its ports are `!Send`) and runs either
//!
//! - **real time** (no episode, or an episode started with `lockstep = 0`): sleep to the next
//!   absolute deadline, serve commands, take actions, tick, publish the state every tick and the
//!   observation (+ event) every 25 ticks; overruns skip whole periods; or
//! - **lockstep** (an episode started with `lockstep = 1`): wait for an action event (1 ms
//!   slices, serving commands in between), then run 25 ticks as fast as possible, publishing the
//!   state every tick, then the observation (+ event). The robot does not advance between
//!   actions; an action gap longer than `stale_action_ms` of wall-clock time is still a stale
//!   hold (counted) so a dead learner is visible in the status.
//!
//! The thread bumps a heartbeat every iteration; the daemon's main thread pings the systemd
//! watchdog only while the heartbeat moves.

use crate::controller::Controller;
use crate::ipc::Endpoint;
use crate::robot::{Pacing, Robot};
use crate::rt::{self, Pacer};
use shared::config::ControllerConfig;
use shared::messages::{CommandRequest, CommandResponse, FaultCode, LoopStats};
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
    let mut was_lockstep = false;
    let host_paced = robot.pacing() == Pacing::Host;
    eprintln!(
        "controller-rt: loop running (instance `{}`, period {} ms)",
        cfg.instance,
        cfg.realtime.period_s * 1e3
    );

    while !shared.shutdown.load(Ordering::Relaxed) {
        shared.heartbeat.fetch_add(1, Ordering::Relaxed);
        if c.lockstep() {
            was_lockstep = true;
            ep.serve_commands(|req| respond(&mut c, robot, &pacer, req));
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
        } else {
            if was_lockstep {
                pacer.rearm();
                was_lockstep = false;
            }
            // A robot whose clock paces the loop blocks in `wait_for_cycle` inside the tick;
            // only a host-paced backend sleeps to our own deadlines.
            let t = if host_paced {
                pacer.wait()
            } else {
                pacer.start_unpaced()
            };
            ep.serve_commands(|req| respond(&mut c, robot, &pacer, req));
            ep.drain_action_events();
            while let Some(a) = ep.next_action() {
                last_action_ns = t;
                let _ = c.submit_action(&a);
            }
            if c.lockstep() {
                // A lockstep episode just started: no wall-clock tick any more.
                last_action_ns = rt::monotonic_ns();
                continue;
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

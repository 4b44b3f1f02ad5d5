//! Real-time plumbing of the 500 Hz loop: CLOCK_MONOTONIC, absolute-deadline sleeps
//! (`clock_nanosleep(TIMER_ABSTIME)`), the overrun policy, SCHED_FIFO / CPU affinity / mlockall
//! (warn and continue where not permitted) and preallocated latency histograms.
//!
//! Overrun policy (as ros2_control's): deadlines lie on a fixed grid `t0 + k T`. A tick that ends
//! after the next deadline is an overrun; the loop then skips whole periods to the first grid
//! point still in the future and counts them, so it never runs a burst of late ticks to "catch
//! up" and never drifts.

use shared::config::RealtimeConfig;
use shared::messages::LoopStats;

/// CLOCK_MONOTONIC now, ns.
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid out-pointer; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (absolute), restarting after signals.
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is valid; a null remainder is allowed with TIMER_ABSTIME.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if r != libc::EINTR {
            return;
        }
    }
}

/// Number of buckets of [`Histogram`]: 32 sub-buckets per power of two up to 2^40 ns (18 min).
const BUCKETS: usize = 64 + 32 * 35;

/// A fixed-size log-linear histogram of nanosecond values (relative error below 1/32 = 3.1%),
/// preallocated so recording never allocates. Max is kept exactly.
#[derive(Clone)]
pub struct Histogram {
    counts: Box<[u64; BUCKETS]>,
    total: u64,
    max: u64,
}

impl std::fmt::Debug for Histogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Histogram(n={}, p50={}, p99={}, max={})",
            self.total,
            self.percentile(0.5),
            self.percentile(0.99),
            self.max
        )
    }
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl Histogram {
    pub fn new() -> Self {
        Self {
            counts: Box::new([0; BUCKETS]),
            total: 0,
            max: 0,
        }
    }

    #[inline]
    fn index(v: u64) -> usize {
        if v < 64 {
            return v as usize;
        }
        let msb = 63 - v.leading_zeros() as usize;
        let shift = msb - 5;
        (32 * shift + (v >> shift) as usize).min(BUCKETS - 1)
    }

    /// Lower bound of bucket `i`.
    fn value(i: usize) -> u64 {
        if i < 64 {
            return i as u64;
        }
        let shift = i / 32 - 1;
        ((i - 32 * shift) as u64) << shift
    }

    #[inline]
    pub fn record(&mut self, v: u64) {
        self.counts[Self::index(v)] += 1;
        self.total += 1;
        self.max = self.max.max(v);
    }

    pub fn count(&self) -> u64 {
        self.total
    }
    pub fn max(&self) -> u64 {
        self.max
    }

    /// The value at quantile `q` in [0, 1] (bucket lower bound; the max for q = 1), 0 if empty.
    pub fn percentile(&self, q: f64) -> u64 {
        if self.total == 0 {
            return 0;
        }
        if q >= 1.0 {
            return self.max;
        }
        let rank = ((q * self.total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return Self::value(i).min(self.max);
            }
        }
        self.max
    }

    /// p50, p99, p99.9, max.
    pub fn summary(&self) -> [u64; 4] {
        [
            self.percentile(0.5),
            self.percentile(0.99),
            self.percentile(0.999),
            self.max,
        ]
    }

    pub fn clear(&mut self) {
        self.counts.fill(0);
        self.total = 0;
        self.max = 0;
    }
}

/// Absolute-deadline pacing of a periodic loop with the overrun policy of the module docs, and
/// the timing statistics.
#[derive(Debug, Clone)]
pub struct Pacer {
    period_ns: u64,
    next_deadline: u64,
    tick_start: u64,
    pub compute: Histogram,
    pub lateness: Histogram,
    pub overruns: u64,
    pub skipped_cycles: u64,
}

impl Pacer {
    pub fn new(period_s: f64) -> Self {
        let period_ns = (period_s * 1e9).round() as u64;
        Self {
            period_ns,
            next_deadline: monotonic_ns() + period_ns,
            tick_start: 0,
            compute: Histogram::new(),
            lateness: Histogram::new(),
            overruns: 0,
            skipped_cycles: 0,
        }
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Restarts the deadline grid one period from now (after lockstep, where there is none).
    pub fn rearm(&mut self) {
        self.next_deadline = monotonic_ns() + self.period_ns;
    }

    /// Sleeps to the next deadline and records the wake-up lateness. Returns the wake time.
    pub fn wait(&mut self) -> u64 {
        sleep_until(self.next_deadline);
        let now = monotonic_ns();
        self.lateness.record(now.saturating_sub(self.next_deadline));
        self.tick_start = now;
        now
    }

    /// Marks the start of a tick that was not preceded by [`Pacer::wait`] (lockstep).
    pub fn start_unpaced(&mut self) -> u64 {
        self.tick_start = monotonic_ns();
        self.tick_start
    }

    /// Ends a tick: records its compute time; applies the overrun policy when `paced`. Returns
    /// the number of periods skipped (0 normally).
    pub fn end(&mut self, paced: bool) -> u64 {
        let now = monotonic_ns();
        self.compute.record(now.saturating_sub(self.tick_start));
        if !paced {
            return 0;
        }
        self.next_deadline += self.period_ns;
        if now > self.next_deadline {
            let k = (now - self.next_deadline) / self.period_ns + 1;
            self.next_deadline += k * self.period_ns;
            self.overruns += 1;
            self.skipped_cycles += k;
            k
        } else {
            0
        }
    }

    /// Fills the timing part of [`LoopStats`].
    pub fn fill(&self, s: &mut LoopStats) {
        s.overruns = self.overruns;
        s.skipped_cycles = self.skipped_cycles;
        s.compute_ns = self.compute.summary();
        s.lateness_ns = self.lateness.summary();
    }
}

/// Applies the real-time settings to the calling thread; returns one warning per setting that
/// was not permitted (the caller logs them and continues).
pub fn apply_realtime(cfg: &RealtimeConfig) -> Vec<String> {
    let mut warnings = Vec::new();
    if cfg.lock_memory {
        // SAFETY: plain syscall without pointers.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
            warnings.push(format!(
                "mlockall failed ({}); continuing without locked memory (raise LimitMEMLOCK)",
                std::io::Error::last_os_error()
            ));
        }
    }
    if let Some(cpu) = cfg.cpu {
        // SAFETY: cpu_set_t is plain data; CPU_SET bounds-checks against its size.
        let r = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if r != 0 {
            warnings.push(format!(
                "pinning the control thread to CPU {cpu} failed ({}); continuing unpinned",
                std::io::Error::last_os_error()
            ));
        }
    }
    if cfg.priority > 0 {
        let param = libc::sched_param {
            sched_priority: cfg.priority as i32,
        };
        // SAFETY: `param` is valid for the call; pthread_self is the calling thread.
        let r =
            unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
        if r != 0 {
            warnings.push(format!(
                "SCHED_FIFO priority {} not permitted ({}); continuing at SCHED_OTHER (raise LimitRTPRIO)",
                cfg.priority,
                std::io::Error::from_raw_os_error(r)
            ));
        }
    }
    warnings
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_percentiles_within_bucket_error() {
        let mut h = Histogram::new();
        for v in 1..=10_000u64 {
            h.record(v * 100);
        }
        let p50 = h.percentile(0.5) as f64;
        assert!((p50 - 500_000.0).abs() / 500_000.0 < 0.032, "{p50}");
        let p99 = h.percentile(0.99) as f64;
        assert!((p99 - 990_000.0).abs() / 990_000.0 < 0.032, "{p99}");
        assert_eq!(h.percentile(1.0), 1_000_000);
        for v in [0u64, 1, 63, 64, 65, 127, 128, 1 << 30, u64::MAX] {
            let i = Histogram::index(v);
            assert!(Histogram::value(i) <= v, "{v}");
        }
    }

    #[test]
    fn pacer_skips_whole_periods_after_an_overrun() {
        let mut p = Pacer::new(0.002);
        p.wait();
        // Simulate a tick that took 5 ms: two whole deadlines (t0+2, t0+4) passed.
        std::thread::sleep(std::time::Duration::from_millis(5));
        let skipped = p.end(true);
        assert!(skipped >= 2, "{skipped}");
        assert_eq!(p.overruns, 1);
        // The next deadline is on the grid and in the future.
        assert!(p.next_deadline > monotonic_ns());
    }
}

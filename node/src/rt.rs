//! Real-time plumbing of the processes' periodic loops: a ticker that sleeps to
//! absolute deadlines on CLOCK_MONOTONIC (the clock of [`crate::monotonic_ns`], with
//! the kernel's high-resolution timers, not the async runtime's millisecond wheel),
//! and SCHED_FIFO and CPU affinity for the loop's own thread when the platform permits.

use crate::monotonic_ns;

/// How the real-time loop's thread is scheduled.
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct RtArgs {
    /// Run the real-time loop's thread under SCHED_FIFO at this priority (1–99). Needs
    /// CAP_SYS_NICE or an RLIMIT_RTPRIO of at least this (`ulimit -r`); without either
    /// the loop runs at normal priority, with a warning.
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=99))]
    pub rt_priority: Option<u8>,
    /// Pin the real-time loop's thread to this CPU (0-based).
    #[arg(long, value_parser = clap::value_parser!(u16).range(0..1024))]
    pub cpu: Option<u16>,
}

/// What the platform refused.
#[derive(Debug, thiserror::Error)]
pub enum RtError {
    #[error(
        "SCHED_FIFO at priority {priority} refused ({source}): it needs CAP_SYS_NICE or `ulimit -r {priority}` \
         (RLIMIT_RTPRIO); the loop runs at normal priority"
    )]
    Priority { priority: u8, source: std::io::Error },
    #[error("pinning to CPU {cpu} refused ({source}); the loop runs on any CPU")]
    Affinity { cpu: u16, source: std::io::Error },
}

impl RtArgs {
    /// Applies the settings to the calling thread; what was refused is returned (the
    /// caller warns and goes on: the loop still runs, only less protected).
    pub fn apply_to_this_thread(&self) -> Vec<RtError> {
        let mut refused = Vec::new();
        if let Some(cpu) = self.cpu {
            // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET writes within it
            // (cpu < 1024 = CPU_SETSIZE); sched_setaffinity reads it through a valid pointer.
            let rc = unsafe {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(usize::from(cpu), &mut set);
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
            };
            if rc != 0 {
                refused.push(RtError::Affinity { cpu, source: std::io::Error::last_os_error() });
            }
        }
        if let Some(priority) = self.rt_priority {
            let param = libc::sched_param { sched_priority: i32::from(priority) };
            // SAFETY: sched_setscheduler reads one sched_param through a valid pointer;
            // pid 0 is the calling thread.
            let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
            if rc != 0 {
                refused.push(RtError::Priority { priority, source: std::io::Error::last_os_error() });
            }
        }
        refused
    }
}

/// Sleeps until `deadline_ns` on CLOCK_MONOTONIC (returns at once if it has passed).
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: clock_nanosleep reads one timespec through a valid pointer; with
        // TIMER_ABSTIME the remainder pointer may be null.
        let rc =
            unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Ticks at a fixed period on absolute deadlines, so a late wake-up does not shift the
/// ticks after it. A tick missed by more than a period is skipped (the next one is the
/// next deadline still ahead), as a real-time loop that fell behind should.
#[derive(Debug, Clone)]
pub struct Ticker {
    period_ns: u64,
    next_ns: u64,
    skipped: u64,
}

impl Ticker {
    /// The first tick at `first_ns`.
    pub fn new(period_ns: u64, first_ns: u64) -> Self {
        Self { period_ns: period_ns.max(1), next_ns: first_ns, skipped: 0 }
    }

    /// Sleeps until the next tick; returns the time woken.
    pub fn wait(&mut self) -> u64 {
        sleep_until_ns(self.next_ns);
        let now = monotonic_ns();
        self.advance(now);
        now
    }

    /// Moves to the deadline after the one just reached at `now_ns`.
    fn advance(&mut self, now_ns: u64) {
        self.next_ns += self.period_ns;
        if now_ns >= self.next_ns {
            let behind = (now_ns - self.next_ns) / self.period_ns + 1;
            self.skipped += behind;
            self.next_ns += behind * self.period_ns;
        }
    }

    /// Ticks skipped because the loop fell more than a period behind.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deadlines_are_absolute_and_missed_ones_are_skipped() {
        let mut t = Ticker::new(1000, 5000);
        t.advance(5100); // woke 100 ns late: the next deadline is still 6000
        assert_eq!((t.next_ns, t.skipped), (6000, 0));
        t.advance(8500); // woke 2.5 periods late: 7000 and 8000 are gone, next is 9000
        assert_eq!((t.next_ns, t.skipped), (9000, 2));
        t.advance(9000);
        assert_eq!((t.next_ns, t.skipped), (10_000, 2));
    }

    #[test]
    fn sleeping_to_a_deadline_does_not_return_before_it() {
        let deadline = monotonic_ns() + 2_000_000;
        sleep_until_ns(deadline);
        assert!(monotonic_ns() >= deadline);
    }
}

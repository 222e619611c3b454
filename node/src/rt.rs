//! Real-time plumbing of the processes' periodic loops: a ticker that sleeps to
//! absolute deadlines on CLOCK_MONOTONIC (the clock of [`crate::monotonic_ns`], with
//! the kernel's high-resolution timers, not the async runtime's millisecond wheel),
//! SCHED_FIFO and CPU affinity for the loop's own thread (plant-sim) or for every
//! thread of the process (controller, can-bridge), and locked memory, each when the
//! platform permits: what it refuses is logged once and the process goes on.

use crate::monotonic_ns;

/// How the real-time loop's thread (plant-sim) or the whole process (the controller,
/// can-bridge) is scheduled.
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct RtArgs {
    /// Run under SCHED_FIFO at this priority (1–99): plant-sim its real-time loop's
    /// thread, the controller and can-bridge every thread (their control path crosses
    /// their async runtime's threads). Needs
    /// CAP_SYS_NICE or an RLIMIT_RTPRIO of at least this (`ulimit -r`); without either
    /// the loop runs at normal priority, with a warning.
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=99))]
    pub rt_priority: Option<u8>,
    /// Pin to this CPU (0-based): the loop's thread or every thread, as above.
    #[arg(long, value_parser = clap::value_parser!(u16).range(0..1024))]
    pub cpu: Option<u16>,
}

/// What the platform refused.
#[derive(Debug, thiserror::Error)]
pub enum RtError {
    #[error(
        "SCHED_FIFO at priority {priority} refused ({source}): it needs CAP_SYS_NICE or `ulimit -r {priority}` \
         (RLIMIT_RTPRIO); it runs at normal priority"
    )]
    Priority { priority: u8, source: std::io::Error },
    #[error("pinning to CPU {cpu} refused ({source}); it runs on any CPU")]
    Affinity { cpu: u16, source: std::io::Error },
    #[error(
        "locking memory refused: RLIMIT_MEMLOCK is {limit_bytes} bytes, and with a finite limit a later \
         allocation could fail; it needs `ulimit -l unlimited` (LimitMEMLOCK=infinity) or CAP_IPC_LOCK; \
         the process runs with its memory unlocked"
    )]
    MemlockLimit { limit_bytes: libc::rlim_t },
    #[error("locking memory refused ({source}); the process runs with its memory unlocked")]
    Memlock { source: std::io::Error },
}

/// A node's start-up: its threads' scheduling and its memory, as asked; each refusal
/// is logged once, as a warning, and the process goes on. The scheduling it runs with
/// (its own, or the one its systemd unit set before it started) is logged too.
pub fn apply_to_process(rt: &RtArgs, mem: &MemArgs) {
    for refused in rt.apply_to_process() {
        tracing::warn!("{refused}");
    }
    let mem_refused = mem.apply();
    if let Some(refused) = &mem_refused {
        tracing::warn!("{refused}");
    }
    let scheduling = scheduling_of_this_thread();
    let locked = mem.lock_memory && mem_refused.is_none();
    if locked || scheduling != "SCHED_OTHER" || rt.rt_priority.is_some() || rt.cpu.is_some() {
        tracing::info!(%scheduling, memory_locked = locked, "real-time settings");
    }
}

/// Whether the process locks its memory.
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct MemArgs {
    /// Lock the process's memory (mlockall: what is mapped now and what is mapped
    /// later, each page from its first touch on), so that the control path never waits
    /// for a page to come back from swap. Needs `ulimit -l unlimited` (the units set
    /// LimitMEMLOCK=infinity) or CAP_IPC_LOCK; without either the process runs
    /// unlocked, with a warning.
    #[arg(long)]
    pub lock_memory: bool,
}

impl MemArgs {
    /// Locks the memory if asked; what was refused is returned.
    pub fn apply(&self) -> Option<RtError> {
        if !self.lock_memory {
            return None;
        }
        lock_memory().err()
    }
}

/// mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT). Only under an unlimited
/// RLIMIT_MEMLOCK or as root: with MCL_FUTURE, a finite limit turns a later mmap or
/// malloc past it into a failed allocation in the middle of a run. MCL_ONFAULT locks
/// each page when first touched, so thread stacks and allocator arenas reserved but
/// never used do not become resident.
pub fn lock_memory() -> Result<(), RtError> {
    let mut lim = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit writes one rlimit through a valid pointer.
    let rc = unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut lim) };
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    if rc == 0 && lim.rlim_cur != libc::RLIM_INFINITY && !root {
        return Err(RtError::MemlockLimit { limit_bytes: lim.rlim_cur });
    }
    // SAFETY: mlockall takes flags only.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE | libc::MCL_ONFAULT) };
    if rc != 0 {
        return Err(RtError::Memlock { source: std::io::Error::last_os_error() });
    }
    Ok(())
}

/// The calling thread's scheduling, as `SCHED_FIFO 40` or `SCHED_OTHER`, for the
/// start-up log (a unit's CPUSchedulingPolicy is set before the process starts).
pub fn scheduling_of_this_thread() -> String {
    // SAFETY: sched_getscheduler and sched_getparam on pid 0 (this thread) with a
    // valid out pointer.
    let (policy, priority) = unsafe {
        let policy = libc::sched_getscheduler(0);
        let mut param = libc::sched_param { sched_priority: 0 };
        libc::sched_getparam(0, &mut param);
        (policy, param.sched_priority)
    };
    match policy {
        libc::SCHED_FIFO => format!("SCHED_FIFO {priority}"),
        libc::SCHED_RR => format!("SCHED_RR {priority}"),
        libc::SCHED_BATCH => "SCHED_BATCH".into(),
        libc::SCHED_IDLE => "SCHED_IDLE".into(),
        _ => "SCHED_OTHER".into(),
    }
}

/// The ids of the process's threads (from /proc/self/task).
fn threads() -> Vec<libc::pid_t> {
    std::fs::read_dir("/proc/self/task")
        .map(|d| d.filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok()).collect())
        .unwrap_or_default()
}

impl RtArgs {
    /// Applies the settings to the calling thread; what was refused is returned (the
    /// caller warns and goes on: the loop still runs, only less protected).
    pub fn apply_to_this_thread(&self) -> Vec<RtError> {
        self.apply_to(&[0])
    }

    /// Applies the settings to every thread the process has now; the threads it starts
    /// later inherit them from their creator. For a process whose control path crosses
    /// its async runtime's threads (the controller, can-bridge): each refusal once.
    pub fn apply_to_process(&self) -> Vec<RtError> {
        if self.cpu.is_none() && self.rt_priority.is_none() {
            return Vec::new();
        }
        self.apply_to(&threads())
    }

    fn apply_to(&self, tids: &[libc::pid_t]) -> Vec<RtError> {
        let mut refused = Vec::new();
        for &tid in tids {
            for e in self.apply_to_thread(tid) {
                if !refused.iter().any(|r: &RtError| std::mem::discriminant(r) == std::mem::discriminant(&e)) {
                    refused.push(e);
                }
            }
        }
        refused
    }

    fn apply_to_thread(&self, tid: libc::pid_t) -> Vec<RtError> {
        let mut refused = Vec::new();
        if let Some(cpu) = self.cpu {
            // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET writes within it
            // (cpu < 1024 = CPU_SETSIZE); sched_setaffinity reads it through a valid pointer.
            let rc = unsafe {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(usize::from(cpu), &mut set);
                libc::sched_setaffinity(tid, std::mem::size_of::<libc::cpu_set_t>(), &set)
            };
            let e = std::io::Error::last_os_error();
            // A thread that ended since the list was read is no refusal.
            if rc != 0 && e.raw_os_error() != Some(libc::ESRCH) {
                refused.push(RtError::Affinity { cpu, source: e });
            }
        }
        if let Some(priority) = self.rt_priority {
            let param = libc::sched_param { sched_priority: i32::from(priority) };
            // SAFETY: sched_setscheduler reads one sched_param through a valid pointer;
            // tid 0 is the calling thread, any other a thread of this process.
            let rc = unsafe { libc::sched_setscheduler(tid, libc::SCHED_FIFO, &param) };
            let e = std::io::Error::last_os_error();
            if rc != 0 && e.raw_os_error() != Some(libc::ESRCH) {
                refused.push(RtError::Priority { priority, source: e });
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
    fn a_process_wide_setting_reaches_every_thread_or_is_refused_once() {
        let (tx, rx) = std::sync::mpsc::channel();
        let parked: Vec<_> = (0..3)
            .map(|_| {
                let tx = tx.clone();
                std::thread::spawn(move || {
                    // SAFETY: gettid has no preconditions.
                    tx.send(unsafe { libc::gettid() }).unwrap();
                    std::thread::park_timeout(std::time::Duration::from_secs(10));
                })
            })
            .collect();
        let tids: Vec<libc::pid_t> = (0..3).map(|_| rx.recv().unwrap()).collect();
        assert!(tids.iter().all(|t| threads().contains(t)), "{tids:?} not in {:?}", threads());
        // Priority 1 (the lowest, so other tests' threads it reaches are not starved) is
        // refused to an unprivileged test and granted to root; either way there is at
        // most one refusal for all the threads.
        let refused = RtArgs { rt_priority: Some(1), cpu: None }.apply_to_process();
        assert!(refused.len() <= 1, "{refused:?}");
        if refused.is_empty() {
            assert_eq!(scheduling_of_this_thread(), "SCHED_FIFO 1");
            for &tid in &tids {
                // SAFETY: sched_getscheduler takes a thread id of this process.
                assert_eq!(unsafe { libc::sched_getscheduler(tid) }, libc::SCHED_FIFO, "thread {tid}");
            }
            let back = libc::sched_param { sched_priority: 0 };
            for tid in threads() {
                // SAFETY: as above, with a valid sched_param.
                unsafe { libc::sched_setscheduler(tid, libc::SCHED_OTHER, &back) };
            }
        } else {
            assert!(matches!(refused[0], RtError::Priority { priority: 1, .. }), "{refused:?}");
        }
        for t in &parked {
            t.thread().unpark();
        }
        for t in parked {
            t.join().unwrap();
        }
        assert_eq!(scheduling_of_this_thread(), "SCHED_OTHER");
    }

    #[test]
    fn memory_is_locked_only_under_an_unlimited_memlock_limit_or_as_root() {
        let mut lim = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
        // SAFETY: getrlimit writes one rlimit through a valid pointer.
        assert_eq!(unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut lim) }, 0);
        // SAFETY: geteuid has no preconditions.
        let root = unsafe { libc::geteuid() } == 0;
        let r = MemArgs { lock_memory: true }.apply();
        match r {
            None => {
                assert!(root || lim.rlim_cur == libc::RLIM_INFINITY);
                // SAFETY: munlockall takes no arguments.
                assert_eq!(unsafe { libc::munlockall() }, 0);
            }
            Some(RtError::MemlockLimit { limit_bytes }) => {
                assert!(!root);
                assert_eq!(limit_bytes, lim.rlim_cur);
            }
            Some(e) => panic!("{e}"),
        }
        assert!(MemArgs { lock_memory: false }.apply().is_none());
    }

    #[test]
    fn sleeping_to_a_deadline_does_not_return_before_it() {
        let deadline = monotonic_ns() + 2_000_000;
        sleep_until_ns(deadline);
        assert!(monotonic_ns() >= deadline);
    }
}

//! The signals that end a run early (SIGINT, SIGTERM, SIGHUP): noted when they arrive,
//! so the run loop stops its nodes in order, finishes the recording and writes the
//! summary (verdict `incomplete`), and `rig` then exits with 128 + the signal's number.

use std::sync::atomic::{AtomicI32, Ordering};
use tokio::signal::unix::{signal, SignalKind};

static RECEIVED: AtomicI32 = AtomicI32::new(0);

/// Starts listening (inside the runtime); from then on these signals no longer kill
/// `rig` at once.
pub fn install() -> anyhow::Result<()> {
    for kind in [SignalKind::interrupt(), SignalKind::terminate(), SignalKind::hangup()] {
        let mut stream = signal(kind)?;
        let number = kind.as_raw_value();
        tokio::spawn(async move {
            while stream.recv().await.is_some() {
                let _ = RECEIVED.compare_exchange(0, number, Ordering::SeqCst, Ordering::SeqCst);
            }
        });
    }
    Ok(())
}

/// The first of them that arrived, if any.
pub fn received() -> Option<i32> {
    match RECEIVED.load(Ordering::SeqCst) {
        0 => None,
        n => Some(n),
    }
}

/// The exit status after `signal`: 128 + its number (130 for SIGINT, 143 for SIGTERM).
pub fn exit_status(signal: i32) -> u8 {
    (128 + signal).clamp(0, 255) as u8
}

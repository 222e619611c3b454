//! The e-stop requests a plant side (plant-sim, can-bridge) heeds.
//!
//! Two keys: [`Keys::estop`], on which the operator and the rig engage the e-stop, and
//! [`Keys::estop_release`], on which only the operator releases it (the access control
//! lets no other identity put there: [`proto::Topic::writers`]). A release that arrives
//! on the engage key came from an identity that may stop the robot but not set it
//! turning again (the rig, or whoever holds its key), and is refused and logged; an
//! "engage" on the release key is the operator's, and engages.

use crate::Sub;
use proto::keys::Keys;
use proto::EStop;
use std::sync::atomic::{AtomicU64, Ordering};
use zenoh::Session;

/// The e-stop requests of one robot, as a plant side heeds them.
pub struct EStops {
    engage: Sub<EStop>,
    release: Sub<EStop>,
    key: String,
    refused: AtomicU64,
}

impl EStops {
    pub async fn declare(session: &Session, keys: &Keys) -> anyhow::Result<Self> {
        Ok(Self {
            engage: Sub::declare(session, keys.estop()).await?,
            release: Sub::declare(session, keys.estop_release()).await?,
            key: keys.estop(),
            refused: AtomicU64::new(0),
        })
    }

    /// The next e-stop request to heed (`engaged`: stop; else release); `None` when the
    /// session closed. A release on the engage key is refused, logged and skipped.
    pub async fn recv(&self) -> Option<EStop> {
        loop {
            let e = tokio::select! {
                e = self.engage.recv() => e?,
                r = self.release.recv() => return r,
            };
            if let Some(e) = self.heeded(e) {
                return Some(e);
            }
        }
    }

    /// [`EStops::recv`] without blocking: the next request waiting, if any.
    pub fn try_recv(&self) -> Option<EStop> {
        while let Some(e) = self.engage.try_recv() {
            if let Some(e) = self.heeded(e) {
                return Some(e);
            }
        }
        self.release.try_recv()
    }

    /// How many releases were refused for coming on the engage key.
    pub fn refused(&self) -> u64 {
        self.refused.load(Ordering::Relaxed)
    }

    fn heeded(&self, e: EStop) -> Option<EStop> {
        if e.engaged {
            return Some(e);
        }
        let n = self.refused.fetch_add(1, Ordering::Relaxed) + 1;
        tracing::warn!(
            key = %self.key,
            sender = ?e.header.sender,
            refused = n,
            "e-stop release refused: only the operator releases the e-stop, on {}/release (rig estop --release)",
            self.key
        );
        None
    }
}

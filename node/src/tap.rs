//! The recorder's copy of the state → command path, taken off that path.
//!
//! In a run the launcher started, the plant side does not make the launcher a third
//! peer of its states and the commands it gets: the launcher does not subscribe to
//! those keys, and the plant side hands a copy of each (its key, the plant side's
//! CLOCK_MONOTONIC just after it put or got it, and its exact bytes) to a [`Tap`]
//! after the put, or as the command is handled; the rig's own controller does the
//! same with its references and telemetry. A thread of the tap's own sends the copies
//! every [`TAP_PERIOD`] over a Unix socket in a private directory to the
//! launcher, which checks the peer's process id and records the copies as it records
//! samples off the wire (ARCHITECTURE.md, "Recording").
//!
//! The stream is [`TapFrame`]s, each a little-endian `u32` length and then the frame
//! in postcard. Copies the tap could not queue are counted and reported as
//! [`TapFrame::Lost`]: the launcher then calls the run incomplete.

use anyhow::{anyhow, Context};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TryRecvError, TrySendError};
use std::sync::Arc;
use std::time::Duration;

/// How often the tap's thread sends what was copied since.
pub const TAP_PERIOD: Duration = Duration::from_millis(10);
/// Copies queued for the tap's thread at most (4 s of a 1 kHz run's states and
/// commands; the thread empties it every [`TAP_PERIOD`]); beyond, they are lost and
/// counted. The queue's slots are made, and resident, when the tap connects.
const TAP_QUEUE: usize = 1 << 13;
/// The longest frame a reader accepts: a copy holds one message (the launcher records
/// no payload over 64 KiB).
pub const MAX_FRAME_BYTES: usize = 1 << 20;

/// One frame of the tap's stream; the tap's thread writes its key borrowed
/// (`TapFrame<&str>`), a reader gets it owned.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum TapFrame<K = String> {
    /// A message as the plant side put it or got it: its key, its CLOCK_MONOTONIC
    /// time then (ns), and its exact bytes.
    Copy { key: K, time_ns: u64, payload: Vec<u8> },
    /// Copies lost so far (the queue was full), counted since the tap started.
    Lost(u64),
}

impl<K: Serialize> TapFrame<K> {
    /// The frame as it goes on the stream: its length, then its postcard bytes.
    pub fn encode_into(&self, out: &mut Vec<u8>) {
        let at = out.len();
        out.extend_from_slice(&[0; 4]);
        // Serialising strings, integers and bytes into a Vec cannot fail.
        postcard::to_io(self, &mut *out).expect("postcard serialisation into a Vec is infallible");
        let len = (out.len() - at - 4) as u32;
        out[at..at + 4].copy_from_slice(&len.to_le_bytes());
    }
}

/// Why a tap stream could not be read on.
#[derive(Debug, thiserror::Error)]
pub enum TapReadError {
    #[error("a tap frame of {0} bytes (at most {MAX_FRAME_BYTES})")]
    TooLong(usize),
    #[error("a tap frame that does not decode: {0}")]
    Malformed(postcard::Error),
    #[error("reading the tap: {0}")]
    Io(#[from] std::io::Error),
}

/// Reads the next frame; `None` at the end of the stream.
pub fn read_frame(r: &mut impl std::io::Read) -> Result<Option<TapFrame>, TapReadError> {
    let mut len = [0u8; 4];
    match r.read_exact(&mut len) {
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
        other => other?,
    }
    let len = u32::from_le_bytes(len) as usize;
    if len > MAX_FRAME_BYTES {
        return Err(TapReadError::TooLong(len));
    }
    let mut body = vec![0u8; len];
    r.read_exact(&mut body)?;
    postcard::from_bytes(&body).map(Some).map_err(TapReadError::Malformed)
}

enum Item {
    Copy { key: Arc<str>, time_ns: u64, payload: Vec<u8> },
    Flush(SyncSender<()>),
}

/// The plant side's end of the tap; clones share one queue and thread.
#[derive(Clone)]
pub struct Tap {
    tx: SyncSender<Item>,
    lost: Arc<AtomicU64>,
}

impl Tap {
    /// Connects to the launcher's socket at `path` and starts the tap's thread.
    pub fn connect(path: &Path) -> anyhow::Result<Self> {
        let stream = UnixStream::connect(path).with_context(|| format!("connecting the tap to {}", path.display()))?;
        let (tx, rx) = mpsc::sync_channel(TAP_QUEUE);
        let lost: Arc<AtomicU64> = Arc::default();
        let counted = lost.clone();
        std::thread::Builder::new()
            .name("tap".into())
            .spawn(move || send_loop(stream, rx, &counted))
            .context("starting the tap's thread")?;
        Ok(Self { tx, lost })
    }

    /// This tap for the messages of one key, the key held once for all of them.
    pub fn for_key(&self, key: &str) -> KeyTap {
        KeyTap { tap: self.clone(), key: key.into() }
    }

    /// Waits (at most `timeout`) until everything copied so far was written to the
    /// socket: before the plant side's final status, which travels by Zenoh.
    pub fn flush(&self, timeout: Duration) -> anyhow::Result<()> {
        let (ack, done) = mpsc::sync_channel(1);
        self.tx.send(Item::Flush(ack)).map_err(|_| anyhow!("the tap's thread has ended"))?;
        done.recv_timeout(timeout).map_err(|_| anyhow!("the tap was not flushed within {timeout:?}"))
    }

    /// Copies lost so far.
    pub fn lost(&self) -> u64 {
        self.lost.load(Ordering::Relaxed)
    }

    /// [`Tap::flush`] with [`FINAL_FLUSH_TIMEOUT`], before a node's last word (plant-sim's
    /// final status) or its exit; a flush that fails and copies lost are logged (the
    /// launcher learns of both from the stream).
    pub fn final_flush(&self) {
        if let Err(e) = self.flush(FINAL_FLUSH_TIMEOUT) {
            tracing::warn!("{e:#}");
        }
        if self.lost() > 0 {
            tracing::warn!(lost = self.lost(), "the recorder's tap lost copies");
        }
    }
}

/// How long [`Tap::final_flush`] waits.
pub const FINAL_FLUSH_TIMEOUT: Duration = Duration::from_secs(5);

/// A [`Tap`] for one key's messages.
#[derive(Clone)]
pub struct KeyTap {
    tap: Tap,
    key: Arc<str>,
}

impl KeyTap {
    /// Queues a copy of `payload`, put or got on this key at `time_ns`; never blocks
    /// and allocates nothing beyond the queue's slot.
    pub fn copy(&self, time_ns: u64, payload: Vec<u8>) {
        let item = Item::Copy { key: self.key.clone(), time_ns, payload };
        if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) = self.tap.tx.try_send(item) {
            self.tap.lost.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// The tap's thread: every [`TAP_PERIOD`], whatever was queued, in one write.
fn send_loop(mut stream: UnixStream, rx: Receiver<Item>, lost: &AtomicU64) {
    let mut buf = Vec::new();
    let mut reported = 0;
    let mut broken = false;
    loop {
        // Sleeping, not waiting on the queue: a copy does not wake this thread.
        std::thread::sleep(TAP_PERIOD);
        let mut acks = Vec::new();
        let mut closed = false;
        loop {
            match rx.try_recv() {
                Ok(Item::Copy { key, time_ns, payload }) => {
                    TapFrame::Copy { key: &*key, time_ns, payload }.encode_into(&mut buf)
                }
                Ok(Item::Flush(ack)) => {
                    acks.push(ack);
                    break; // write what came before the flush now
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    closed = true;
                    break;
                }
            }
        }
        let now_lost = lost.load(Ordering::Relaxed);
        if now_lost > reported {
            TapFrame::<&str>::Lost(now_lost).encode_into(&mut buf);
            reported = now_lost;
        }
        if !buf.is_empty() && !broken {
            if let Err(e) = stream.write_all(&buf) {
                tracing::warn!("the recorder's tap broke ({e}); the run's recording lacks what follows");
                broken = true;
            }
        }
        buf.clear();
        for ack in acks {
            let _ = ack.send(());
        }
        if closed {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_and_a_bad_length_or_body_is_an_error() {
        let frames = [
            TapFrame::Copy { key: "rig/v3/r/state".into(), time_ns: 7, payload: vec![3, 1, 2] },
            TapFrame::Lost(2),
            TapFrame::Copy { key: String::new(), time_ns: u64::MAX, payload: vec![] },
        ];
        // As the tap's thread writes them, keys borrowed: the same bytes.
        let mut borrowed = Vec::new();
        TapFrame::Copy { key: "rig/v3/r/state", time_ns: 7, payload: vec![3, 1, 2] }.encode_into(&mut borrowed);
        let mut owned = Vec::new();
        frames[0].encode_into(&mut owned);
        assert_eq!(borrowed, owned);
        let mut bytes = Vec::new();
        for f in &frames {
            f.encode_into(&mut bytes);
        }
        let mut r = bytes.as_slice();
        for f in &frames {
            assert_eq!(read_frame(&mut r).unwrap().as_ref(), Some(f));
        }
        assert!(read_frame(&mut r).unwrap().is_none());
        let long = ((MAX_FRAME_BYTES + 1) as u32).to_le_bytes();
        assert!(matches!(read_frame(&mut long.as_slice()), Err(TapReadError::TooLong(_))));
        let junk = [2u8, 0, 0, 0, 9, 9];
        assert!(matches!(read_frame(&mut junk.as_slice()), Err(TapReadError::Malformed(_))));
        let cut = [5u8, 0, 0, 0, 1];
        assert!(matches!(read_frame(&mut cut.as_slice()), Err(TapReadError::Io(_))));
    }

    #[test]
    fn copies_arrive_in_order_and_a_flush_waits_for_them() {
        let dir = std::env::temp_dir().join(format!("rig-tap-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("tap.sock");
        let _ = std::fs::remove_file(&path);
        let listener = std::os::unix::net::UnixListener::bind(&path).unwrap();
        let tap = Tap::connect(&path).unwrap();
        let (mut conn, _) = listener.accept().unwrap();
        let k = tap.for_key("k");
        for i in 0..100u64 {
            k.copy(i, vec![i as u8]);
        }
        tap.flush(Duration::from_secs(10)).unwrap();
        conn.set_nonblocking(true).unwrap();
        // Everything before the flush is readable now, without waiting.
        let mut got = Vec::new();
        let mut all = Vec::new();
        let mut chunk = [0u8; 4096];
        loop {
            match std::io::Read::read(&mut conn, &mut chunk) {
                Ok(0) => break,
                Ok(n) => all.extend_from_slice(&chunk[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) => panic!("{e}"),
            }
        }
        let mut r = all.as_slice();
        while let Some(f) = read_frame(&mut r).unwrap() {
            got.push(f);
        }
        let want: Vec<TapFrame> =
            (0..100u64).map(|i| TapFrame::Copy { key: "k".into(), time_ns: i, payload: vec![i as u8] }).collect();
        assert_eq!(got, want);
        assert_eq!(tap.lost(), 0);
        let _ = std::fs::remove_dir_all(&dir);
    }
}

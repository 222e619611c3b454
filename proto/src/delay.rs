//! The loop delay the plant side measures (docs/src/model.md, "Loop delay"): for every
//! command it applies, the time from the sample instant of the state the command
//! answers to the instant the command takes effect, on the plant side's own clock.
//! [`DelayMeter`] collects it and makes the [`LoopDelay`] message; a
//! [`DelayHistogram`] has fixed, log-spaced bins, so histograms of any two runs can be
//! compared and added bin by bin.

use crate::{Header, LatencySummary};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Bins per decade of a [`DelayHistogram`] (each about 7.5 % wide).
pub const BINS_PER_DECADE: u32 = 32;
/// The lower edge of the first log-spaced bin; below it is bin 0.
pub const FIRST_EDGE_NS: u64 = 1_000;
/// Decades the log-spaced bins cover (1 µs to 10 s); above is the last bin.
pub const DECADES: u32 = 7;
/// Bins of a [`DelayHistogram`]: [0, 1 µs), the log-spaced ones, [10 s, ∞).
pub const BINS: usize = (BINS_PER_DECADE * DECADES) as usize + 2;
/// Samples the window percentiles of a [`LoopDelay`] are over.
pub const WINDOW_SAMPLES: usize = 1000;

/// Counts of delays in fixed log-spaced bins ([`DelayHistogram::edges_ns`]).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct DelayHistogram {
    /// [`BINS`] counts.
    pub counts: Vec<u64>,
}

impl Default for DelayHistogram {
    fn default() -> Self {
        Self { counts: vec![0; BINS] }
    }
}

impl DelayHistogram {
    /// The bin of a delay.
    pub fn bin_of(ns: u64) -> usize {
        if ns < FIRST_EDGE_NS {
            return 0;
        }
        let decades = (ns as f64 / FIRST_EDGE_NS as f64).log10();
        let i = (decades * f64::from(BINS_PER_DECADE)).floor() as usize + 1;
        // Rounding in the logarithm may put an edge value one bin off: settle by the edges.
        let mut i = i.min(BINS - 1);
        while i > 1 && ns < Self::edges_ns(i).0 {
            i -= 1;
        }
        while i < BINS - 1 && ns >= Self::edges_ns(i).1 {
            i += 1;
        }
        i
    }

    /// The edges [lo, hi) of bin `i` (hi = `u64::MAX` for the last).
    pub fn edges_ns(i: usize) -> (u64, u64) {
        let edge = |k: usize| (FIRST_EDGE_NS as f64 * 10f64.powf(k as f64 / f64::from(BINS_PER_DECADE))).round() as u64;
        match i {
            0 => (0, FIRST_EDGE_NS),
            i if i >= BINS - 1 => (edge(BINS - 2), u64::MAX),
            i => (edge(i - 1), edge(i)),
        }
    }

    pub fn record(&mut self, ns: u64) {
        if self.counts.len() != BINS {
            self.counts.resize(BINS, 0);
        }
        self.counts[Self::bin_of(ns)] += 1;
    }

    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }

    /// The nearest-rank percentile `p` (0..=1), as the geometric middle of its bin
    /// (to the bins' resolution); `None` if empty.
    pub fn percentile_ns(&self, p: f64) -> Option<u64> {
        let total = self.total();
        if total == 0 {
            return None;
        }
        let rank = ((total as f64 * p).ceil() as u64).clamp(1, total);
        let mut seen = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                let (lo, hi) = Self::edges_ns(i);
                return Some(match i {
                    0 => lo.midpoint(hi),
                    _ if hi == u64::MAX => lo,
                    _ => (lo as f64 * hi as f64).sqrt().round() as u64,
                });
            }
        }
        None
    }

    /// The non-empty bins: (lo, hi, count).
    pub fn bins(&self) -> impl Iterator<Item = (u64, u64, u64)> + '_ {
        self.counts.iter().enumerate().filter(|(_, &c)| c > 0).map(|(i, &c)| {
            let (lo, hi) = Self::edges_ns(i);
            (lo, hi, c)
        })
    }
}

/// The plant side's loop delay, published periodically and at the end of a run.
/// Key: [`crate::keys::Keys::loop_delay`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LoopDelay {
    pub header: Header,
    /// Commands measured since the start.
    pub samples: u64,
    /// The last command's delay.
    pub latest_ns: u64,
    /// Exact percentiles over the last [`WINDOW_SAMPLES`] commands.
    pub window: LatencySummary,
    /// The largest delay since the start.
    pub max_ns: u64,
    /// Every delay since the start.
    pub histogram: DelayHistogram,
}

/// Collects loop delays; sans-IO (the caller passes each delay in).
#[derive(Debug, Clone, Default)]
pub struct DelayMeter {
    window: VecDeque<u64>,
    histogram: DelayHistogram,
    samples: u64,
    latest_ns: u64,
    max_ns: u64,
    seq: u64,
}

impl DelayMeter {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn record(&mut self, ns: u64) {
        if self.window.len() == WINDOW_SAMPLES {
            self.window.pop_front();
        }
        self.window.push_back(ns);
        self.histogram.record(ns);
        self.samples += 1;
        self.latest_ns = ns;
        self.max_ns = self.max_ns.max(ns);
    }

    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// The message of what was measured so far; `header.seq` is the meter's own.
    pub fn message(&mut self, mut header: Header) -> LoopDelay {
        header.seq = self.seq;
        self.seq += 1;
        let mut w: Vec<u64> = self.window.iter().copied().collect();
        LoopDelay {
            header,
            samples: self.samples,
            latest_ns: self.latest_ns,
            window: summarize(&mut w),
            max_ns: self.max_ns,
            histogram: self.histogram.clone(),
        }
    }
}

/// Exact nearest-rank percentiles of `samples` (sorted in place).
pub fn summarize(samples: &mut [u64]) -> LatencySummary {
    if samples.is_empty() {
        return LatencySummary::default();
    }
    samples.sort_unstable();
    let pct = |p: f64| samples[((samples.len() as f64 * p).ceil() as usize).max(1) - 1];
    LatencySummary {
        samples: samples.len() as u64,
        p50_ns: pct(0.50),
        p90_ns: pct(0.90),
        p99_ns: pct(0.99),
        max_ns: samples[samples.len() - 1],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_are_contiguous_log_spaced_and_every_value_lands_in_its_own() {
        let mut prev_hi = 0;
        for i in 0..BINS {
            let (lo, hi) = DelayHistogram::edges_ns(i);
            assert_eq!(lo, prev_hi, "bin {i} starts where bin {} ends", i.wrapping_sub(1));
            assert!(hi > lo);
            if i > 1 && i < BINS - 1 {
                let width = hi as f64 / lo as f64;
                assert!((width - 10f64.powf(1.0 / 32.0)).abs() < 1e-3, "bin {i}: {lo}..{hi}");
            }
            prev_hi = hi;
            assert_eq!(DelayHistogram::bin_of(lo), i, "lower edge of bin {i}");
            if hi != u64::MAX {
                assert_eq!(DelayHistogram::bin_of(hi - 1), i, "just below the upper edge of bin {i}");
            }
        }
        assert_eq!(DelayHistogram::edges_ns(BINS - 1).0, 10_000_000_000, "the last bin starts at 10 s");
    }

    #[test]
    fn percentiles_come_from_the_bins_within_their_resolution() {
        let mut h = DelayHistogram::default();
        assert_eq!(h.percentile_ns(0.5), None);
        for ms in 1..=100u64 {
            h.record(ms * 1_000_000);
        }
        assert_eq!(h.total(), 100);
        for (p, want_ms) in [(0.5, 50.0), (0.9, 90.0), (0.99, 99.0)] {
            let got = h.percentile_ns(p).unwrap() as f64 / 1e6;
            assert!((got / want_ms - 1.0).abs() < 0.04, "p{p}: {got} ms, want {want_ms} ms");
        }
    }

    #[test]
    fn the_meter_keeps_a_window_the_run_maximum_and_the_latest() {
        let mut m = DelayMeter::new();
        for i in 0..(WINDOW_SAMPLES as u64 + 500) {
            m.record(if i == 3 { 9_000_000 } else { 1_000 + i });
        }
        let header = Header {
            seq: 99,
            stamp_ns: 5,
            clock: crate::ClockKind::Monotonic,
            sender: crate::SenderId { role: crate::Role::CanBridge, instance: 0 },
        };
        let msg = m.message(header);
        assert_eq!((msg.header.seq, msg.samples), (0, 1500));
        assert_eq!(msg.latest_ns, 1_000 + 1499);
        assert_eq!(msg.max_ns, 9_000_000, "the run's maximum outlives the window");
        assert_eq!(msg.window.samples, WINDOW_SAMPLES as u64);
        assert_eq!(msg.window.max_ns, 1_000 + 1499, "the window holds the last samples only");
        assert_eq!(msg.histogram.total(), 1500);
        assert_eq!(m.message(header).header.seq, 1);
    }
}

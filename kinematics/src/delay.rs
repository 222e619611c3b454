//! The actuation delay model shared by plant-sim (`[plant.latency]`) and the emulated
//! drives in lockstep (`virtual-drive --actuation-delay-s`), so both add the same delay
//! to the same commands (docs/model.md, "Actuation delay"): a command answering the
//! state sampled at t takes effect at t + τ, τ = the fixed part plus a seeded uniform
//! part in [0, jitter]; commands keep their order. Deterministic: the same seed gives
//! the same delays.

/// SplitMix64: a seeded stream of uniform numbers.
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in (0, 1].
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }
}

/// The delay model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LatencyParams {
    pub actuation_delay_ns: u64,
    pub actuation_jitter_ns: u64,
    pub seed: u64,
}

/// Due times of commands under a [`LatencyParams`].
#[derive(Debug, Clone)]
pub struct DelaySchedule {
    params: LatencyParams,
    rng: SplitMix64,
    last_due_ns: u64,
}

impl DelaySchedule {
    pub fn new(params: LatencyParams) -> Self {
        Self { params, rng: SplitMix64::new(params.seed), last_due_ns: 0 }
    }

    pub fn params(&self) -> LatencyParams {
        self.params
    }

    /// The due time of the next command, answering the state sampled at `sampled_ns`.
    /// Commands keep their order, like frames on a bus: none is due before the one
    /// sent ahead of it.
    pub fn due_ns(&mut self, sampled_ns: u64) -> u64 {
        let p = self.params;
        let jitter = match p.actuation_jitter_ns {
            0 => 0,
            j => (self.rng.uniform() * j as f64) as u64,
        };
        let due = (sampled_ns + p.actuation_delay_ns + jitter).max(self.last_due_ns);
        self.last_due_ns = due;
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn due_times_are_delayed_bounded_ordered_and_seeded() {
        let p = LatencyParams { actuation_delay_ns: 20, actuation_jitter_ns: 100, seed: 5 };
        let (mut a, mut b) = (DelaySchedule::new(p), DelaySchedule::new(p));
        let mut last = 0;
        for k in 0..1000u64 {
            let due = a.due_ns(k * 10);
            assert_eq!(due, b.due_ns(k * 10), "same seed, same delays");
            assert!(due >= k * 10 + 20 && due <= (k * 10 + 120).max(last), "step {k}: {due}");
            assert!(due >= last, "in order");
            last = due;
        }
        let mut fixed = DelaySchedule::new(LatencyParams { actuation_delay_ns: 7, actuation_jitter_ns: 0, seed: 0 });
        assert_eq!(fixed.due_ns(100), 107);
    }
}

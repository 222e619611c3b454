//! The actuation delay model shared by plant-sim (`[plant.latency]`) and the emulated
//! drives in lockstep (`virtual-drive --actuation-delay-s`), so both add the same delay
//! to the same commands (docs/src/model.md, "Actuation delay"): a command answering the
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

/// One bin of a delay distribution: delays in [lo, hi), drawn with this weight.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DelayBin {
    pub lo_ns: u64,
    pub hi_ns: u64,
    pub weight: u64,
}

/// The delay model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LatencyParams {
    pub actuation_delay_ns: u64,
    /// Upper end of the seeded uniform part (unused with a histogram).
    pub actuation_jitter_ns: u64,
    pub seed: u64,
    /// Instead of the uniform part: a delay drawn from these bins (by weight, then
    /// uniform within the bin), e.g. the loop delay measured on a bench.
    pub histogram: Option<std::sync::Arc<[DelayBin]>>,
}

impl LatencyParams {
    /// A fixed delay and a uniform jitter.
    pub fn uniform(actuation_delay_ns: u64, actuation_jitter_ns: u64, seed: u64) -> Self {
        Self { actuation_delay_ns, actuation_jitter_ns, seed, histogram: None }
    }

    /// The largest delay the model gives.
    pub fn max_ns(&self) -> u64 {
        let random = match &self.histogram {
            Some(h) => h.iter().map(|b| b.hi_ns).max().unwrap_or(0),
            None => self.actuation_jitter_ns,
        };
        self.actuation_delay_ns + random
    }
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
        Self { rng: SplitMix64::new(params.seed), params, last_due_ns: 0 }
    }

    pub fn params(&self) -> &LatencyParams {
        &self.params
    }

    /// The due time of the next command, answering the state sampled at `sampled_ns`.
    /// Commands keep their order, like frames on a bus: none is due before the one
    /// sent ahead of it.
    pub fn due_ns(&mut self, sampled_ns: u64) -> u64 {
        let random = match (&self.params.histogram, self.params.actuation_jitter_ns) {
            (Some(bins), _) => draw(bins, &mut self.rng),
            (None, 0) => 0,
            (None, j) => (self.rng.uniform() * j as f64) as u64,
        };
        let due = (sampled_ns + self.params.actuation_delay_ns + random).max(self.last_due_ns);
        self.last_due_ns = due;
        due
    }
}

/// A delay from `bins`: a bin by weight, then uniform within it.
fn draw(bins: &[DelayBin], rng: &mut SplitMix64) -> u64 {
    let total: u64 = bins.iter().map(|b| b.weight).sum();
    if total == 0 {
        return 0;
    }
    let mut pick = ((rng.uniform() * total as f64).ceil() as u64).clamp(1, total);
    let within = rng.uniform();
    for b in bins {
        if pick <= b.weight {
            return b.lo_ns + (within * b.hi_ns.saturating_sub(b.lo_ns) as f64) as u64;
        }
        pick -= b.weight;
    }
    0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn due_times_are_delayed_bounded_ordered_and_seeded() {
        let p = LatencyParams::uniform(20, 100, 5);
        let (mut a, mut b) = (DelaySchedule::new(p.clone()), DelaySchedule::new(p));
        let mut last = 0;
        for k in 0..1000u64 {
            let due = a.due_ns(k * 10);
            assert_eq!(due, b.due_ns(k * 10), "same seed, same delays");
            assert!(due >= k * 10 + 20 && due <= (k * 10 + 120).max(last), "step {k}: {due}");
            assert!(due >= last, "in order");
            last = due;
        }
        let mut fixed = DelaySchedule::new(LatencyParams::uniform(7, 0, 0));
        assert_eq!(fixed.due_ns(100), 107);
    }

    #[test]
    fn histogram_delays_follow_the_bins_weights() {
        let bins: std::sync::Arc<[DelayBin]> =
            vec![DelayBin { lo_ns: 1000, hi_ns: 2000, weight: 3 }, DelayBin { lo_ns: 5000, hi_ns: 6000, weight: 1 }]
                .into();
        let p = LatencyParams { actuation_delay_ns: 10, actuation_jitter_ns: 0, seed: 9, histogram: Some(bins) };
        assert_eq!(p.max_ns(), 6010);
        let mut s = DelaySchedule::new(p);
        let (mut low, mut high) = (0, 0);
        for k in 0..4000u64 {
            // Sample instants far apart, so the order rule never lifts a delay.
            let d = s.due_ns(k * 1_000_000) - k * 1_000_000 - 10;
            match d {
                1000..2000 => low += 1,
                5000..6000 => high += 1,
                _ => panic!("delay {d} outside the bins"),
            }
        }
        let share = f64::from(low) / 4000.0;
        assert!((share - 0.75).abs() < 0.03, "{low} low, {high} high");
    }
}

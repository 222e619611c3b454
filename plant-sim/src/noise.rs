//! Seeded randomness: SplitMix64, and Gaussian noise by the Box–Muller transform. Deterministic, so a
//! noisy run is reproducible from its seed.

pub use kinematics::delay::SplitMix64;

#[derive(Debug, Clone)]
pub struct Gaussian {
    rng: SplitMix64,
    spare: Option<f64>,
}

impl Gaussian {
    pub fn new(seed: u64) -> Self {
        Self { rng: SplitMix64::new(seed), spare: None }
    }

    fn uniform(&mut self) -> f64 {
        self.rng.uniform()
    }

    /// A standard normal sample.
    pub fn sample(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let r = (-2.0 * self.uniform().ln()).sqrt();
        let phi = 2.0 * std::f64::consts::PI * self.uniform();
        self.spare = Some(r * phi.sin());
        r * phi.cos()
    }
}

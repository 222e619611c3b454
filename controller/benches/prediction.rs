//! The control loop's step (`ControlLoop::handle_state`: time base, reference, law,
//! outputs) with the delay compensation of `[controller.latency]` next to without, on
//! the fuzzy controller at 1 kHz: horizons of 20 ms and 100 ms keep 20 and 100 commands
//! in flight for the prediction to integrate over. Prints the per-step percentiles of
//! each, measured in this run, and their ratio to the step without prediction (the
//! target: at most 2×).
//!
//! `cargo bench -p controller --bench prediction`

use controller::{ControlLoop, ControllerConfig, Handled};
use proto::{ClockKind, ControllerKind, Header, Pose, RobotState, Role, SenderId, WheelSpeeds};
use std::hint::black_box;
use std::path::Path;
use std::time::Instant;

const BATCHES: usize = 200;
const STEPS_PER_BATCH: u64 = 500;

fn config(horizon_ns: Option<u64>) -> ControllerConfig {
    let deploy = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy");
    let file = deploy.join("scenarios/paper.toml");
    let text = std::fs::read_to_string(&file).unwrap();
    let fuzzy = |rel: &Path| {
        let path = deploy.join("scenarios").join(rel);
        let text = std::fs::read_to_string(&path).unwrap();
        Ok((path, text))
    };
    let mut c = ControllerConfig::from_texts(&file, &text, ControllerKind::Fuzzy, &fuzzy).unwrap();
    c.prediction_horizon_ns = horizon_ns;
    c
}

/// Nanoseconds per step of each batch: states along the reference circle, 1 ms apart.
fn measure(horizon_ns: Option<u64>) -> Vec<f64> {
    let id = SenderId { role: Role::Controller, instance: 0 };
    let sender = SenderId { role: Role::PlantSim, instance: 0 };
    let mut l = ControlLoop::new(&config(horizon_ns), id);
    let mut seq = 0u64;
    let mut per_step = Vec::with_capacity(BATCHES);
    for batch in 0..BATCHES + 10 {
        let start = Instant::now();
        for _ in 0..STEPS_PER_BATCH {
            let t = seq as f64 * 1e-3;
            let header = Header { seq, stamp_ns: seq * 1_000_000, clock: ClockKind::Sim, sender };
            let pose = Pose { x_m: 2.0 * (t.cos()) + 0.01, y_m: 2.0 * t.sin(), theta_rad: t + 1.57 };
            let state = RobotState { header, pose, wheels: WheelSpeeds { right_rad_s: 15.0, left_rad_s: 11.0 } };
            let out = l.handle_state(black_box(&state), 0);
            assert!(matches!(out, Handled::Fresh(_)), "every state is answered");
            black_box(out);
            seq += 1;
        }
        // The first batches warm caches and fill the commands in flight.
        if batch >= 10 {
            per_step.push(start.elapsed().as_nanos() as f64 / STEPS_PER_BATCH as f64);
        }
    }
    per_step.sort_by(f64::total_cmp);
    per_step
}

fn pct(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() as f64 * p).ceil() as usize).clamp(1, sorted.len()) - 1]
}

fn main() {
    // Interleaved rounds, so a busy moment of the machine hits every variant alike.
    let variants = [
        ("without prediction", None),
        ("prediction, 20 ms", Some(20_000_000)),
        ("prediction, 100 ms", Some(100_000_000)),
    ];
    let mut samples: Vec<Vec<f64>> = vec![Vec::new(); variants.len()];
    for _ in 0..3 {
        for (i, (_, h)) in variants.iter().enumerate() {
            samples[i].extend(measure(*h));
        }
    }
    let base = {
        let mut s = samples[0].clone();
        s.sort_by(f64::total_cmp);
        pct(&s, 0.5)
    };
    println!("control loop step, fuzzy, 1 kHz ({} batches of {STEPS_PER_BATCH} steps each)", samples[0].len());
    for ((name, _), s) in variants.iter().zip(&mut samples) {
        s.sort_by(f64::total_cmp);
        let (p50, p90, p99) = (pct(s, 0.5), pct(s, 0.9), pct(s, 0.99));
        let ratio = p50 / base;
        let mark = if ratio <= 2.0 { "within 2×" } else { "MORE THAN 2× SLOWER" };
        println!("  {name:<20} p50 {p50:>7.0} ns  p90 {p90:>7.0} ns  p99 {p99:>7.0} ns  ×{ratio:.2} ({mark})");
    }
}

//! Throughput of `rig sweep`: paper-scenario runs (5 s at 1 kHz, fuzzy gains, in
//! process, lockstep) per minute on every core and on one, against the target of
//! 1000 runs per minute on a 2-core machine. Prints; asserts nothing (a shared machine
//! is noisy): `cargo bench --bench sweep`.

use rig::batch::matrix::{run_sweep, Options, Sweep};
use std::path::Path;

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = std::env::temp_dir().join(format!("rig-bench-sweep-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // 120 cells of the paper scenario, the true wheel radius 0.95…1.05 × r.
    let scales: Vec<String> = (0..120).map(|i| format!("{}", 0.95 + 0.1 * i as f64 / 119.0)).collect();
    let file = dir.join("bench.toml");
    let scenario = root.join("deploy/scenarios/paper.toml");
    std::fs::write(
        &file,
        format!(
            "scenario = {:?}\n[axes]\ncontroller = [\"fuzzy\"]\nwheel_radius_scale = [{}]\n",
            scenario.display().to_string(),
            scales.join(", ")
        ),
    )
    .unwrap();
    let sweep = Sweep::load(&file).unwrap();
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let mut rates = Vec::new();
    for jobs in [1, cores] {
        let out = dir.join(format!("out-{jobs}"));
        let run = run_sweep(
            &sweep,
            &Options { out: &out, jobs, traces: false, restart: true, shard: None, progress: &|_, _| {} },
        )
        .unwrap();
        let per_min = run.results.len() as f64 / run.wall_time_s * 60.0;
        println!(
            "sweep/{jobs}-thread: {} fuzzy paper runs in {:.2} s: {per_min:.0} runs/min ({:.1} ms a run)",
            run.results.len(),
            run.wall_time_s,
            run.wall_time_s * 1e3 / run.results.len() as f64 * jobs as f64
        );
        rates.push(per_min);
    }
    println!(
        "sweep: {cores} threads {:.0} runs/min = {:.2}× the target of 1000 runs/min; {:.2}× one thread",
        rates[1],
        rates[1] / 1000.0,
        rates[1] / rates[0]
    );
    let _ = std::fs::remove_dir_all(&dir);
}

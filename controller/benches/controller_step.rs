//! The cost of one control step of each law, at a state in the middle of the paper
//! scenario's transient, and of one fuzzy evaluation alone with the exact centroid (the
//! default) and with scikit-fuzzy's sampled one (the reference). Target: the fuzzy
//! step ≤ 1 µs here.

use controller::config::fuzzy_from_text;
use controller::fuzzy::Centroid;
use controller::reference::RefSample;
use controller::ControllerConfig;
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use kinematics::Pose;
use proto::ControllerKind;
use std::path::Path;

fn deploy(rel: &str) -> (std::path::PathBuf, String) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy").join(rel);
    let text = std::fs::read_to_string(&path).unwrap();
    (path, text)
}

fn config(kind: ControllerKind) -> ControllerConfig {
    let (file, text) = deploy("scenarios/paper.toml");
    let fuzzy = |rel: &Path| Ok(deploy(&format!("scenarios/{}", rel.display())));
    ControllerConfig::from_texts(&file, &text, kind, &fuzzy).unwrap()
}

fn step(c: &mut Criterion) {
    let pose = Pose::new(2.05, -0.4, 1.7);
    let r = RefSample { t_s: 0.1, pose: Pose::new(1.99, 0.2, 1.67), v_m_s: 2.0, omega_rad_s: 1.0, v_dot_m_s2: 0.0 };
    let mut group = c.benchmark_group("controller_step");
    for (name, kind) in [
        ("conventional", ControllerKind::Conventional),
        ("fuzzy", ControllerKind::Fuzzy),
        ("kanayama", ControllerKind::Kanayama),
    ] {
        let mut law = config(kind).law;
        group.bench_function(name, |b| b.iter(|| law.step(black_box(&pose), black_box(&r), black_box(0.001))));
    }
    group.finish();
    let (file, text) = deploy("fuzzy/table1.toml");
    let mut fuzzy = fuzzy_from_text(&file, &text).unwrap();
    let mut out = [0.0; 2];
    c.bench_function("fuzzy_table1_evaluate", |b| b.iter(|| fuzzy.evaluate(black_box(&[0.37]), &mut out)));
    let mut sampled = fuzzy.clone().with_centroid(Centroid::Sampled);
    c.bench_function("fuzzy_table1_evaluate_sampled", |b| b.iter(|| sampled.evaluate(black_box(&[0.37]), &mut out)));
}

criterion_group!(benches, step);
criterion_main!(benches);

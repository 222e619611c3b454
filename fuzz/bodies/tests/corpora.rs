//! Replays the committed corpus of every fuzz target (`fuzz/corpus/<target>/`) through
//! its body on the stable toolchain: CI has no nightly toolchain to fuzz with, but
//! every input found or seeded stays a regression test. A target without a corpus
//! fails the test, so none is skipped unseen.

use std::path::Path;

#[test]
fn every_fuzz_targets_corpus_replays_without_a_panic() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../corpus");
    for (target, body) in fuzz_bodies::TARGETS {
        let dir = root.join(target);
        let mut inputs: Vec<_> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}: every fuzz target needs a committed corpus", dir.display()))
            .map(|e| e.unwrap().path())
            .collect();
        inputs.sort();
        assert!(inputs.len() >= 3, "{target}: {} inputs in {}, at least 3 expected", inputs.len(), dir.display());
        for input in &inputs {
            let data = std::fs::read(input).unwrap();
            let outcome = std::panic::catch_unwind(|| body(&data));
            assert!(outcome.is_ok(), "{target}: {} panics", input.display());
        }
        eprintln!("{target}: {} inputs replayed", inputs.len());
    }
}

/// The replay can fail: an input that panics a body is reported.
#[test]
fn a_panicking_input_is_caught_and_reported() {
    fn body(data: &[u8]) {
        assert!(data.is_empty(), "not empty");
    }
    assert!(std::panic::catch_unwind(|| body(b"x")).is_err());
    assert!(std::panic::catch_unwind(|| body(b"")).is_ok());
}

//! `rig recover` never loses a byte: it refuses what is no MCAP file and what is
//! already complete (unless `--force`, which still keeps the original), keeps the
//! original as FILE.cut, never overwrites an existing .cut, and never writes over an
//! existing `--out`.

mod common;

use common::*;
use std::path::{Path, PathBuf};

/// Every file in `dir` with its bytes.
fn files(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut all: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .filter(|e| e.path().is_file())
        .map(|e| (e.path(), std::fs::read(e.path()).unwrap()))
        .collect();
    all.sort();
    all
}

fn recover(args: &[&std::ffi::OsStr]) -> (bool, String) {
    let out = rig().arg("recover").args(args).output().unwrap();
    let said = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (out.status.success(), said)
}

/// A complete recording of a short in-process run.
fn complete_recording(dir: &Path) -> Vec<u8> {
    let scenario = scenario_with(dir, &[("duration_s", "1.0")]);
    let run = dir.join("run");
    let out = rig()
        .args(["sim", "--in-process", "--controller", "fuzzy", "--scenario"])
        .arg(&scenario)
        .arg("--out")
        .arg(&run)
        .output();
    let out = out.unwrap();
    let bytes =
        std::fs::read(run.join("run.mcap")).unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stderr)));
    assert!(bytes.starts_with(b"\x89MCAP0\r\n") && bytes.ends_with(b"\x89MCAP0\r\n"));
    bytes
}

#[test]
fn what_is_no_mcap_file_is_refused_and_left_as_it_was() {
    let dir = scratch("recover-not-mcap");
    let mut random = vec![0u8; 4096];
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    for b in &mut random {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        *b = x as u8;
    }
    for (name, bytes) in [
        ("notmcap.toml", b"[timing]\ncontrol_period_s = 0.001\n".to_vec()),
        ("random.mcap", random),
        ("empty.mcap", Vec::new()),
        ("magic-only.mcap", b"\x89MCA".to_vec()),
    ] {
        let sub = dir.join(name.replace('.', "-"));
        std::fs::create_dir_all(&sub).unwrap();
        let file = sub.join(name);
        std::fs::write(&file, &bytes).unwrap();
        let before = files(&sub);
        let (ok, said) = recover(&[file.as_os_str()]);
        assert!(!ok && said.contains("is not an MCAP file"), "{name}: {said}");
        assert_eq!(files(&sub), before, "{name}: the directory changed");
        let probe = sub.join("probe.mcap");
        let (ok, said) = recover(&[file.as_os_str(), "--out".as_ref(), probe.as_os_str()]);
        assert!(!ok && said.contains("is not an MCAP file"), "{name} --out: {said}");
        assert_eq!(files(&sub), before, "{name} --out: the directory changed");
    }
}

#[test]
fn a_complete_file_is_refused_unless_forced_and_then_its_original_is_kept() {
    let dir = scratch("recover-complete");
    let bytes = complete_recording(&dir);
    let file = dir.join("rec.mcap");
    std::fs::write(&file, &bytes).unwrap();
    let (ok, said) = recover(&[file.as_os_str()]);
    assert!(!ok && said.contains("is a complete MCAP file"), "{said}");
    assert_eq!(std::fs::read(&file).unwrap(), bytes);
    assert!(!dir.join("rec.mcap.cut").exists());
    let (ok, said) = recover(&[file.as_os_str(), "--force".as_ref()]);
    assert!(ok, "{said}");
    assert!(said.contains("kept the original as") && said.contains("rec.mcap.cut"), "{said}");
    assert_eq!(std::fs::read(dir.join("rec.mcap.cut")).unwrap(), bytes, "the original is kept byte for byte");
    let rewritten = std::fs::read(&file).unwrap();
    assert!(rewritten.ends_with(b"\x89MCAP0\r\n"), "the rewritten file is complete");
}

#[test]
fn twice_on_a_cut_file_keeps_every_original_and_never_overwrites_a_cut() {
    let dir = scratch("recover-twice");
    let bytes = complete_recording(&dir);
    let cut_bytes = bytes[..bytes.len() * 2 / 3].to_vec();
    let file = dir.join("run.mcap");
    std::fs::write(&file, &cut_bytes).unwrap();
    // --out never writes over a file.
    let taken = dir.join("taken.mcap");
    std::fs::write(&taken, b"precious").unwrap();
    let (ok, said) = recover(&[file.as_os_str(), "--out".as_ref(), taken.as_os_str()]);
    assert!(!ok && said.contains("exists"), "{said}");
    assert_eq!(std::fs::read(&taken).unwrap(), b"precious");
    // First: the cut original becomes run.mcap.cut (FILE.cut), run.mcap is whole.
    let (ok, said) = recover(&[file.as_os_str()]);
    assert!(ok, "{said}");
    let cut = dir.join("run.mcap.cut");
    assert_eq!(std::fs::read(&cut).unwrap(), cut_bytes);
    let first = std::fs::read(&file).unwrap();
    assert!(first.ends_with(b"\x89MCAP0\r\n"), "{said}");
    let n: u64 = said.split_whitespace().skip_while(|w| *w != "recovered").nth(1).unwrap().parse().unwrap();
    assert!(n > 0, "{said}");
    // Second: complete now, so refused; forced, the .cut stays and the first result
    // is kept beside it.
    let (ok, said) = recover(&[file.as_os_str()]);
    assert!(!ok && said.contains("complete"), "{said}");
    assert_eq!(std::fs::read(&file).unwrap(), first);
    let (ok, said) = recover(&[file.as_os_str(), "--force".as_ref()]);
    assert!(ok, "{said}");
    assert_eq!(std::fs::read(&cut).unwrap(), cut_bytes, "the first .cut was overwritten");
    assert_eq!(std::fs::read(dir.join("run.mcap.cut.1")).unwrap(), first);
    assert!(said.contains("run.mcap.cut.1"), "{said}");
    // A .cut already there (an older one) is never written over.
    std::fs::write(dir.join("again.mcap"), &cut_bytes).unwrap();
    std::fs::write(dir.join("again.mcap.cut"), b"an older cut").unwrap();
    let (ok, said) = recover(&[dir.join("again.mcap").as_os_str()]);
    assert!(ok, "{said}");
    assert_eq!(std::fs::read(dir.join("again.mcap.cut")).unwrap(), b"an older cut");
    assert_eq!(std::fs::read(dir.join("again.mcap.cut.1")).unwrap(), cut_bytes);
}

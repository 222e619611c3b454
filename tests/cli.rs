//! Command-line conventions (docs/src/reference.md, "Commands"): each binary's `--version` names it,
//! one flag name per concept with the old spellings still accepted, `--json` output,
//! shell completions, man pages and the documented exit codes.

mod common;

use common::*;
use std::process::Command;

fn exe(name: &str) -> Command {
    let path = if name == "rig" { std::path::PathBuf::from(env!("CARGO_BIN_EXE_rig")) } else { sibling_binary(name) };
    let mut c = Command::new(path);
    c.current_dir(repo());
    c
}

#[test]
fn every_binary_names_itself_in_its_version() {
    for name in ["rig", "controller", "plant-sim", "can-bridge", "virtual-drive", "ros2-bridge"] {
        let out = run_ok(exe(name).arg("--version"));
        assert!(out.starts_with(&format!("{name} ")), "{name} --version: {out}");
    }
}

#[test]
fn the_new_flag_names_and_the_old_spellings_mean_the_same() {
    // A bad control law is a usage error (exit 2) under either name.
    for flag in ["--controller", "--kind"] {
        let out = exe("controller").args([flag, "bogus"]).output().unwrap();
        let said = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{flag}: {said}");
        assert!(said.contains("bogus"), "{flag}: {said}");
    }
    // A missing bridge file is read (and so reported, exit 1) under either name.
    for (config, can) in [("--bridge-config", "--can"), ("--config", "--interface")] {
        let out = exe("can-bridge").args([config, "/nonexistent/bridge.toml", can, "can0"]).output().unwrap();
        let said = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{config}: {said}");
        assert!(said.contains("/nonexistent/bridge.toml"), "{config}: {said}");
    }
    // A usage error of rig is exit 2.
    assert_eq!(exe("rig").arg("sim").output().unwrap().status.code(), Some(2));
}

#[test]
fn json_output_of_a_run_and_its_replay() {
    let dir = scratch("cli-json");
    let scenario = scenario_with(&dir, &[("duration_s", "0.5")]);
    let out = dir.join("run");
    let said = run_ok(
        exe("rig")
            .args(["sim", "--controller", "kanayama", "--json", "--scenario"])
            .arg(&scenario)
            .arg("--out")
            .arg(&out),
    );
    let summary: serde_json::Value = serde_json::from_str(said.trim()).unwrap_or_else(|e| panic!("{e}: {said}"));
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary, on_disk, "--json prints the run's summary.json");
    let said = run_ok(exe("rig").args(["replay", "--json"]).arg(out.join("run.mcap")));
    let replay: serde_json::Value = serde_json::from_str(said.trim()).unwrap_or_else(|e| panic!("{e}: {said}"));
    assert_eq!(replay["identical"], true, "{replay}");
    assert_eq!(replay["controller"], "kanayama", "{replay}");
    assert_eq!(replay["compared"], 500, "{replay}");
}

#[test]
fn completions_and_man_pages() {
    let bash = run_ok(exe("rig").args(["completions", "bash"]));
    assert!(bash.contains("_rig()") && bash.contains("sweep-delay") && bash.contains("--controller"), "{bash}");
    let fish = run_ok(exe("rig").args(["completions", "fish"]));
    assert!(fish.contains("complete -c rig"), "{fish}");
    // As the node binaries take it, too.
    assert_eq!(run_ok(exe("rig").args(["--completions", "bash"])), bash);
    let dir = scratch("cli-man");
    run_ok(exe("rig").args(["man", "--out"]).arg(&dir));
    // A reader that stops after one line: rig ends quietly, no panic (exit 101).
    let again = dir.join("again").display().to_string();
    for args in [&["man", "--out", &again][..], &["completions", "bash"][..], &["--completions", "zsh"][..]] {
        use std::io::BufRead;
        let mut child = exe("rig")
            .args(args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let mut first = String::new();
        std::io::BufReader::new(child.stdout.take().unwrap()).read_line(&mut first).unwrap();
        assert!(!first.is_empty(), "rig {args:?} printed nothing");
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.code() != Some(101) && !stderr.contains("panicked"), "rig {args:?} | head -1: {stderr}");
    }
    let sim = std::fs::read_to_string(dir.join("rig-sim.1")).unwrap();
    assert!(sim.contains(".TH RIG-SIM 1") && sim.contains("controller"), "{sim}");
    for page in ["rig.1", "rig-hil.1", "rig-router.1", "rig-start.1", "rig-completions.1"] {
        assert!(dir.join(page).is_file(), "{page} missing");
    }
    // The node binaries: each answers --completions and --man itself (without its
    // required options), and rig man collected each page.
    for (name, option) in [
        ("controller", "--controller"),
        ("plant-sim", "--retransmit-ms"),
        ("can-bridge", "--can"),
        ("virtual-drive", "--can"),
        ("ros2-bridge", "--robot"),
    ] {
        let bash = run_ok(exe(name).args(["--completions", "bash"]));
        let function = format!("_{}()", name.replace('-', "__"));
        assert!(bash.contains(&function) && bash.contains(option), "{name} --completions bash: {bash}");
        let zsh = run_ok(exe(name).args(["--completions", "zsh"]));
        assert!(zsh.contains(&format!("#compdef {name}")), "{name} --completions zsh: {zsh}");
        let page = run_ok(exe(name).arg("--man"));
        assert!(
            page.contains(&format!(".TH {} 1", name.to_uppercase())) && page.contains(&option.replace('-', "\\-")),
            "{name} --man: {page}"
        );
        let written =
            std::fs::read_to_string(dir.join(format!("{name}.1"))).unwrap_or_else(|e| panic!("{name}.1: {e}"));
        assert_eq!(written, page, "rig man wrote {name}.1 as {name} --man prints it");
        // Beside each other (or any option) they are an error, not a run.
        let out = exe(name).args(["--man", "--completions", "bash"]).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{name} --man --completions bash");
    }
    // Every page has its exit statuses and environment, and every page a page names
    // (`rig-sweep-merge(1)`) was written.
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.ends_with(".1"))
        .collect();
    assert!(names.contains(&"rig-sweep-merge.1".to_owned()), "{names:?}");
    for name in &names {
        let page = std::fs::read_to_string(dir.join(name)).unwrap().replace("\\-", "-");
        assert!(page.contains(".SH \"EXIT STATUS\"") && page.contains(".SH ENVIRONMENT"), "{name}");
        for (i, _) in page.match_indices("(1)") {
            let start = page[..i].rfind(|c: char| !(c.is_ascii_alphanumeric() || c == '-')).map_or(0, |s| s + 1);
            let named = format!("{}.1", &page[start..i]);
            assert!(names.contains(&named), "{name} names {named}, which rig man did not write");
        }
    }
}

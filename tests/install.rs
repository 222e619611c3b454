//! Installed binaries work in any directory: copied out of the build tree, run in an
//! empty directory, `rig sim` finds its default scenario in the embedded copy (written
//! to the cache), and `$RIG_CONFIG_DIR` comes before it.

mod common;

use std::path::Path;
use std::process::Command;

fn installed(dir: &Path) -> std::path::PathBuf {
    let bin = dir.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    for name in ["rig", "plant-sim", "controller"] {
        std::fs::copy(common::sibling_binary(name), bin.join(name)).unwrap();
    }
    bin
}

fn sim(bin: &Path, cwd: &Path, home: &Path, config_dir: Option<&Path>) -> serde_json::Value {
    let mut cmd = Command::new(bin.join("rig"));
    cmd.args(["sim", "--controller", "fuzzy", "--robot", "installed"])
        .current_dir(cwd)
        .env("HOME", home)
        .env_remove("XDG_CACHE_HOME")
        .env_remove("RIG_CONFIG_DIR");
    if let Some(d) = config_dir {
        cmd.env("RIG_CONFIG_DIR", d);
    }
    common::run_ok(&mut cmd);
    serde_json::from_str(&std::fs::read_to_string(cwd.join("runs/sim/summary.json")).unwrap()).unwrap()
}

#[test]
fn installed_rig_sim_runs_outside_the_repo_on_the_embedded_defaults() {
    let dir = common::scratch("installed");
    let bin = installed(&dir);
    let (cwd, home) = (dir.join("work"), dir.join("home"));
    std::fs::create_dir_all(&cwd).unwrap();
    let s = sim(&bin, &cwd, &home, None);
    assert_eq!(s["verdict"]["outcome"], "tracked", "{s:#}");
    assert_eq!(s["steps"], 5000, "the paper scenario: 5 s at 1 kHz");
    let scenario = s["scenario"].as_str().unwrap();
    assert!(scenario.starts_with(home.join(".cache/rig/defaults-").to_str().unwrap()), "{scenario}");
    let cached = std::fs::read_to_string(scenario).unwrap();
    assert_eq!(cached, std::fs::read_to_string(common::paper_scenario()).unwrap());

    // $RIG_CONFIG_DIR comes first: a shorter paper scenario there is the default.
    let config = dir.join("config");
    std::fs::create_dir_all(config.join("scenarios")).unwrap();
    std::fs::create_dir_all(config.join("fuzzy")).unwrap();
    let short = cached.replace("duration_s = 5.0", "duration_s = 0.5");
    assert_ne!(short, cached);
    std::fs::write(config.join("scenarios/paper.toml"), short).unwrap();
    std::fs::copy(common::repo().join("deploy/fuzzy/table1.toml"), config.join("fuzzy/table1.toml")).unwrap();
    let s = sim(&bin, &cwd, &home, Some(&config));
    assert_eq!(s["steps"], 500, "{s:#}");
}

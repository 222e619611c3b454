//! Every figure the README and the guide show is what the rig draws now: each is made
//! again from the committed files (scenarios, sweep files) by the command that made it,
//! and must equal the committed PNG byte for byte (the runs are lockstep and the sweeps
//! in process, so they are deterministic, and the drawing embeds its font). A figure a
//! page shows that no recipe here makes fails too.
//!
//! After a change that moves a figure on purpose: `RIG_UPDATE_FIGURES=1 cargo test
//! --release --test figures` writes the new ones into docs/src/figures/ (and still
//! fails, naming them, so that nothing is updated unseen).

mod common;

use common::*;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// A figure of docs/src/figures/: its file, the command line that draws it (from the
/// repository's root), and where that command writes it under its output directory.
struct Recipe {
    figure: &'static str,
    command: &'static str,
    output: &'static str,
}

const RECIPES: [Recipe; 5] = [
    Recipe {
        figure: "fig2_errors.png",
        command:
            "rig compare --out OUT/compare && rig report OUT/compare/conventional OUT/compare/fuzzy --out OUT/report",
        output: "report/fig2_errors.png",
    },
    Recipe {
        figure: "sweep_verdict.png",
        command: "rig sweep deploy/sweeps/robustness.toml --out OUT/robustness",
        output: "robustness/verdict.png",
    },
    Recipe {
        figure: "sweep_rms.png",
        command: "rig sweep deploy/sweeps/robustness.toml --out OUT/robustness",
        output: "robustness/rms.png",
    },
    Recipe {
        figure: "limits_verdict.png",
        command: "rig sweep deploy/sweeps/limits.toml --out OUT/limits",
        output: "limits/verdict.png",
    },
    // Through MuJoCo: the sweep file's `plant_cmd` runs `python3`, here the test venv's.
    Recipe {
        figure: "dynamics_verdict.png",
        command: "rig sweep deploy/sweeps/dynamics.toml --out OUT/dynamics",
        output: "dynamics/verdict.png",
    },
];

/// The figures the pages show: every `](…figures/NAME)` of the README and the guide.
fn shown() -> BTreeSet<String> {
    let mut pages = vec![repo().join("README.md")];
    for e in std::fs::read_dir(repo().join("docs/src")).unwrap() {
        pages.push(e.unwrap().path());
    }
    let mut out = BTreeSet::new();
    for p in pages.iter().filter(|p| p.extension().is_some_and(|e| e == "md")) {
        let text = std::fs::read_to_string(p).unwrap();
        for piece in text.split("](").skip(1) {
            let target = piece.split(')').next().unwrap();
            if let Some(name) = target.rsplit_once("figures/").map(|(_, n)| n) {
                out.insert(name.to_owned());
            }
        }
    }
    out
}

/// Runs a recipe's command line with `rig` the built one, `OUT` the scratch directory,
/// and `python3` (of deploy/sweeps/dynamics.toml's `plant_cmd`) the Python that has
/// mujoco (python/requirements-mujoco.txt).
fn make(command: &str, out: &Path) {
    for part in command.split(" && ") {
        let line = part.replace("OUT", &out.display().to_string());
        let mut words = line.split_whitespace();
        assert_eq!(words.next(), Some("rig"));
        let mut c = rig();
        if line.contains("dynamics.toml") {
            let bin = python_with_mujoco().parent().unwrap().to_owned();
            let path = std::env::join_paths(
                std::iter::once(bin).chain(std::env::split_paths(&std::env::var_os("PATH").unwrap_or_default())),
            )
            .unwrap();
            c.env("PATH", path);
        }
        run_ok(c.args(words).current_dir(repo()));
    }
}

/// Each cell of the dynamics sweep was a run whose plant was the MuJoCo program.
fn check_dynamics_cells(dir: &Path) {
    let summary = std::fs::read_to_string(dir.join("summary.md")).unwrap();
    assert!(summary.contains("Plant: the program `python3 ../../python/examples/mujoco_plant.py`"), "{summary}");
    let mut runs = 0;
    for e in std::fs::read_dir(dir.join("cells")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "run") {
            let log = std::fs::read_to_string(p.join("plant.log")).unwrap_or_default();
            assert!(log.contains("rig_plant: ready"), "{}: {log}", p.display());
            let run: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(p.join("summary.json")).unwrap()).unwrap();
            assert_eq!(run["plant_cmd"], "python3 ../../python/examples/mujoco_plant.py", "{}", p.display());
            runs += 1;
        }
    }
    assert_eq!(runs, 36, "a run through MuJoCo per cell");
}

#[test]
fn every_figure_the_pages_show_is_what_its_command_draws_now() {
    let shown = shown();
    assert!(shown.len() >= 4, "the pages show {shown:?}");
    let known: BTreeSet<String> = RECIPES.iter().map(|r| r.figure.to_owned()).collect();
    let unmade: Vec<&String> = shown.difference(&known).collect();
    assert!(unmade.is_empty(), "figures shown that no recipe of tests/figures.rs makes: {unmade:?}");
    let out = scratch("figures");
    let mut made = BTreeSet::new();
    let mut stale = Vec::new();
    let update = std::env::var_os("RIG_UPDATE_FIGURES").is_some_and(|v| v == "1");
    for r in &RECIPES {
        if made.insert(r.command) {
            make(r.command, &out);
            if r.command.contains("dynamics.toml") {
                check_dynamics_cells(&out.join("dynamics"));
            }
        }
        let drawn = std::fs::read(out.join(r.output)).unwrap();
        let committed_path: PathBuf = repo().join("docs/src/figures").join(r.figure);
        let committed = std::fs::read(&committed_path).unwrap_or_default();
        if drawn != committed {
            stale.push(format!("docs/src/figures/{} is not what `{}` draws now", r.figure, r.command));
            if update {
                std::fs::write(&committed_path, &drawn).unwrap();
            }
        }
    }
    assert!(
        stale.is_empty(),
        "{}\n{}",
        stale.join("\n"),
        if update {
            "written anew: look at them, then commit"
        } else {
            "RIG_UPDATE_FIGURES=1 cargo test --release --test figures writes them"
        }
    );
}

#[test]
fn the_drawing_is_deterministic_so_a_stale_figure_is_the_only_difference() {
    // Two draws of the same sweep give the same bytes: a difference above is the code's.
    let out = scratch("figures-twice");
    for d in ["a", "b"] {
        run_ok(rig().args(["sweep", "deploy/sweeps/profiles.toml", "--out"]).arg(out.join(d)).current_dir(repo()));
    }
    for f in ["verdict.png", "rms.png"] {
        let (a, b) = (std::fs::read(out.join("a").join(f)).unwrap(), std::fs::read(out.join("b").join(f)).unwrap());
        assert!(!a.is_empty() && a == b, "{f} differs between two draws of one sweep");
    }
}

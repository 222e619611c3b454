//! `rig sweep`: a cell is the same run as `rig sim --in-process` of the same scenario,
//! byte for byte; the axes change what they name; a stopped sweep resumes; bad sweep
//! files are reported with the file, the key and what is allowed.

mod common;

use std::path::{Path, PathBuf};

fn sweep_file(dir: &Path, name: &str, body: &str) -> PathBuf {
    let path = dir.join(name);
    let scenario = common::paper_scenario();
    std::fs::write(&path, format!("scenario = {:?}\n{body}", scenario.display().to_string())).unwrap();
    path
}

fn rows(csv: &str) -> Vec<Vec<String>> {
    csv.lines().skip(1).map(|l| l.split(',').map(str::to_owned).collect()).collect()
}

#[test]
fn a_sweep_cell_is_the_in_process_run_of_its_scenario_byte_for_byte() {
    let dir = common::scratch("sweep-cell");
    let file =
        sweep_file(&dir, "two.toml", "[axes]\ncontroller = [\"kanayama\", \"fuzzy\"]\nwheel_radius_scale = [2.0]\n");
    let out = dir.join("out");
    let text = common::run_ok(common::rig().arg("sweep").arg(&file).arg("--out").arg(&out).arg("--traces"));
    assert!(text.contains("2 cells (2 run, 0 resumed)"), "{text}");
    let results = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let rows = rows(&results);
    assert_eq!(rows.len(), 2, "{results}");
    // The same scenario written by hand: the paper's with r = 2 × 0.15 m.
    let by_hand = common::scenario_with(&dir, &[("wheel_radius_m", "0.3")]);
    for (cell, kind) in [(0, "kanayama"), (1, "fuzzy")] {
        let sim = dir.join(format!("sim-{kind}"));
        let _ = common::rig()
            .args(["sim", "--in-process", "--controller", kind, "--out"])
            .arg(&sim)
            .arg("--scenario")
            .arg(&by_hand)
            .status()
            .unwrap();
        let want = std::fs::read(sim.join("trace.csv")).expect("rig sim wrote its trace");
        let got = std::fs::read(out.join(format!("cells/{cell:05}.trace.csv"))).unwrap();
        assert!(got == want, "cell {cell} ({kind}) differs from rig sim --in-process of the same scenario");
        assert_eq!(rows[cell][1], kind);
        assert_eq!(rows[cell][4], "2", "wheel_radius_scale column");
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(sim.join("summary.json")).unwrap()).unwrap();
        assert_eq!(rows[cell][13], summary["verdict"]["outcome"].as_str().unwrap(), "verdict of cell {cell}");
        let rms: f64 = rows[cell][14].parse().unwrap();
        assert_eq!(rms, summary["rms_position_error_m"].as_f64().unwrap(), "RMS of cell {cell}");
    }
    // Kanayama's law needs r: at twice the radius it tracks worse than the fuzzy one.
    let rms = |i: usize| rows[i][14].parse::<f64>().unwrap();
    assert!(rms(0) > rms(1), "kanayama {} vs fuzzy {}", rms(0), rms(1));
    for f in ["summary.md", "verdict.svg", "rms.svg"] {
        assert!(out.join(f).metadata().unwrap().len() > 100, "{f}");
    }
    for f in ["verdict.png", "rms.png"] {
        assert_eq!(&std::fs::read(out.join(f)).unwrap()[..4], b"\x89PNG", "{f}");
    }
}

#[test]
fn every_axis_reaches_the_cell_scenario() {
    let dir = common::scratch("sweep-axes");
    let body = r#"
[axes]
controller = ["conventional"]
compensation = ["delay"]
profile = ["line"]
wheel_radius_scale = [0.5]
half_track_scale = [2.0]
actuation_delay_s = [0.004]
position_noise_std_m = [0.001]
heading_noise_std_rad = [0.002]
wheel_speed_noise_std_rad_s = [0.003]
wheel_speed_limit_rad_s = [50.0]
motor_time_constant_s = [0.02]
seed = [7]

[profile.line]
reference = { profile = "line", v_m_s = 1.5, start = { x_m = 0.0, y_m = 0.0, theta_rad = 0.0 } }
plant.start = { x_m = 0.0, y_m = -1.0, theta_rad = 0.0 }
"#;
    let file = sweep_file(&dir, "axes.toml", body);
    let out = dir.join("out");
    common::run_ok(common::rig().arg("sweep").arg(&file).arg("--out").arg(&out));
    let cell: toml::Table = std::fs::read_to_string(out.join("cells/00000.toml")).unwrap().parse().unwrap();
    let get = |path: &str| {
        let mut v = toml::Value::Table(cell.clone());
        for p in path.split('.') {
            v = v.get(p).unwrap_or_else(|| panic!("no {path}")).clone();
        }
        v
    };
    for (path, want) in [
        ("plant.wheel_radius_m", toml::Value::Float(0.075)),
        ("plant.half_track_m", 1.5.into()),
        ("plant.latency.actuation_delay_s", 0.004.into()),
        ("plant.noise.position_std_m", 0.001.into()),
        ("plant.noise.heading_std_rad", 0.002.into()),
        ("plant.noise.wheel_speed_std_rad_s", 0.003.into()),
        ("plant.wheel_speed_limit_rad_s", 50.0.into()),
        ("plant.motor_time_constant_s", 0.02.into()),
        ("plant.noise.seed", 7.into()),
        ("plant.latency.seed", 7.into()),
        ("plant.start.y_m", (-1.0).into()),
        ("reference.profile", "line".into()),
        ("reference.v_m_s", 1.5.into()),
        ("controller.latency.mode", "fixed".into()),
        ("controller.latency.horizon_s", 0.004.into()),
    ] {
        assert_eq!(get(path), want, "{path}");
    }
    let results = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let row = &rows(&results)[0];
    assert_eq!(
        row[1..13].join(","),
        "conventional,delay,line,0.5,2,0.004,0.001,0.002,0.003,50,0.02,7",
        "parameter columns"
    );
    // The MuJoCo columns, last: the scenario has no [plant.mujoco].
    assert_eq!(row[20..].join(","), "default,default", "{results}");
}

#[test]
fn a_stopped_sweep_resumes_and_ends_with_the_same_results() {
    let dir = common::scratch("sweep-resume");
    let file = sweep_file(
        &dir,
        "six.toml",
        "[axes]\ncontroller = [\"conventional\", \"fuzzy\"]\nactuation_delay_s = [0.0, 0.01, 0.03]\n",
    );
    let out = dir.join("out");
    common::run_ok(common::rig().arg("sweep").arg(&file).arg("--out").arg(&out));
    let full = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert_eq!(rows(&full).len(), 6);
    // As a killed sweep leaves it: two rows out of order, a row cut in the middle.
    let lines: Vec<&str> = full.lines().collect();
    let cut = format!("{}\n{}\n{}\n{}", lines[0], lines[4], lines[2], &lines[5][..10]);
    std::fs::write(out.join("results.csv"), cut).unwrap();
    let text = common::run_ok(common::rig().arg("sweep").arg(&file).arg("--out").arg(&out));
    assert!(text.contains("6 cells (4 run, 2 resumed)"), "{text}");
    assert_eq!(std::fs::read_to_string(out.join("results.csv")).unwrap(), full);
    // Another sweep into the same directory is refused, not mixed in.
    let other = sweep_file(&dir, "six.toml", "[axes]\ncontroller = [\"kanayama\"]\n");
    let o = common::rig().arg("sweep").arg(&other).arg("--out").arg(&out).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--restart"), "{err}");
    assert_eq!(std::fs::read_to_string(out.join("results.csv")).unwrap(), full, "the results are kept");
}

/// `limit_rad_s` sets one wheel speed limit for the plant and the controller (`none`:
/// neither has one), `saturation` the controller's; both are results.csv columns of
/// their names, at the end of the row.
#[test]
fn the_limit_axes_set_the_plant_and_the_controller_alike() {
    let dir = common::scratch("sweep-limits");
    let body =
        "[axes]\ncontroller = [\"kanayama\"]\nlimit_rad_s = [\"none\", 25.0]\nsaturation = [\"clip\", \"scale\"]\n";
    let file = sweep_file(&dir, "limits.toml", body);
    let out = dir.join("out");
    common::run_ok(common::rig().arg("sweep").arg(&file).arg("--out").arg(&out));
    let cell = |i: usize| -> toml::Table {
        std::fs::read_to_string(out.join(format!("cells/{i:05}.toml"))).unwrap().parse().unwrap()
    };
    let plant_limit = |t: &toml::Table| t["plant"]["wheel_speed_limit_rad_s"].as_float().unwrap();
    // Cells: (none, clip), (none, scale), (25, clip), (25, scale).
    for i in [0, 1] {
        assert_eq!(plant_limit(&cell(i)), f64::INFINITY, "cell {i}");
        assert!(cell(i)["controller"].get("limits").is_none(), "cell {i}: no controller limits");
    }
    for (i, sat) in [(2, "clip"), (3, "scale")] {
        let t = cell(i);
        assert_eq!(plant_limit(&t), 25.0, "cell {i}");
        let limits = &t["controller"]["limits"];
        assert_eq!(limits["wheel_speed_limit_rad_s"].as_float(), Some(25.0), "cell {i}");
        assert_eq!(limits["saturation"].as_str(), Some(sat), "cell {i}");
    }
    let results = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert!(results
        .lines()
        .next()
        .unwrap()
        .ends_with(",max_abs_wheel_command_rad_s,limit_rad_s,saturation,mujoco_friction,mujoco_torque_limit_n_m"));
    let rows = rows(&results);
    let tails: Vec<String> = rows.iter().map(|r| r[18..20].join(",")).collect();
    assert_eq!(tails, ["none,clip", "none,scale", "25,clip", "25,scale"]);
    // The plant's limit column shows the cell's plant; the commands stay within the limit.
    for r in &rows[2..] {
        assert_eq!(r[10], "25");
        assert!(r[17].parse::<f64>().unwrap() <= 25.0, "max |command| {}", r[17]);
    }
    assert!(rows[0][17].parse::<f64>().unwrap() > 25.0, "the paper's Kanayama transient passes 25 rad/s unlimited");
}

#[test]
fn bad_sweep_files_name_the_file_the_key_and_what_is_allowed() {
    let dir = common::scratch("sweep-bad");
    for (body, want) in [
        ("[axes]\nwheel_radius = [1.0]\n", "`axes.wheel_radius` = …: must be one of wheel_radius_scale,"),
        ("[axes]\nactuation_delay_s = [-1.0]\n", "`axes.actuation_delay_s` = -1.0: must be numbers in [0, 10]"),
        (
            "[axes]\ncontroller = [\"pid\"]\n",
            "`axes.controller` = \"pid\": must be one of conventional, fuzzy, kanayama",
        ),
        ("[axes]\nseed = []\n", "`axes.seed` = []: must be a non-empty list of values"),
        ("[axes]\nprofile = [\"spiral\"]\n", "`axes.profile` = \"spiral\": must be one of "),
        (
            "[axes]\nlimit_rad_s = [-3.0]\n",
            "`axes.limit_rad_s` = -3.0: must be numbers > 0 [rad/s], or \"none\" for no limit",
        ),
        ("[axes]\nsaturation = [\"soft\"]\n", "`axes.saturation` = \"soft\": must be one of clip, scale"),
        (
            "[axes]\nlimit_rad_s = [30.0]\nwheel_speed_limit_rad_s = [20.0]\n",
            "`axes.wheel_speed_limit_rad_s` = …: must be swept without limit_rad_s",
        ),
        (
            "[axes]\nseed = [1]\n[heatmap]\nx = \"seed\"\ny = \"motor_time_constant_s\"\n",
            "`heatmap.y` = motor_time_constant_s: must be a swept axis other than controller and compensation (seed)",
        ),
        (
            "[axes]\nmujoco_friction = [0.5]\n",
            "`axes.mujoco_friction` = …: must be swept only with a plant program that reads it (`plant_cmd`",
        ),
        ("[axes]\nmujoco_torque_limit_n_m = [0.0]\n", "`axes.mujoco_torque_limit_n_m` = 0.0: must be numbers in"),
        ("plant_cmd = \"  \"\n", "`plant_cmd` = \"  \": must be a command line"),
    ] {
        let file = sweep_file(&dir, "bad.toml", body);
        let o = common::rig().arg("sweep").arg(&file).arg("--out").arg(dir.join("out")).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{body} was accepted");
        assert!(err.contains(&format!("invalid sweep file {}", file.display())), "{err}");
        assert!(err.contains(want), "missing {want:?} in:\n{err}");
    }
}

#[test]
fn a_bad_base_scenario_is_named_as_the_users_file_not_a_generated_cell() {
    let dir = common::scratch("sweep-bad-base");
    let paper = std::fs::read_to_string(common::paper_scenario()).unwrap();
    let fuzzy = common::repo().join("deploy/fuzzy/table1.toml");
    let text = paper
        .replace("lambda = 1.0 ", "lambda = -1.0 ")
        .replace("\"../fuzzy/table1.toml\"", &format!("{:?}", fuzzy.display().to_string()));
    assert!(text.contains("lambda = -1.0"), "the paper scenario's lambda line moved");
    let base = dir.join("base.toml");
    std::fs::write(&base, text).unwrap();
    let file = dir.join("sweep.toml");
    let body = "[axes]\ncontroller = [\"fuzzy\"]\nactuation_delay_s = [0.0, 0.01]\n";
    std::fs::write(&file, format!("scenario = {:?}\n{body}", base.display().to_string())).unwrap();
    let o = common::rig().arg("sweep").arg(&file).arg("--out").arg(dir.join("out")).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "a sweep of a bad scenario ran");
    assert!(
        err.contains(&format!("invalid configuration in {}", base.display()))
            && err.contains("`controller.lambda` = -1"),
        "{err}"
    );
    assert!(!err.contains("cells/"), "{err}");
}

/// `rig sweep FILE --shard K/N` on four processes at once (`xargs -P 4`, as a batch
/// engine would start them), then `rig sweep merge`: the results.csv of the unsharded
/// sweep, byte for byte. Missing, overlapping and foreign shards are refused by name.
#[test]
fn four_shards_merged_are_the_unsharded_sweep_byte_for_byte() {
    let dir = common::scratch("sweep-shards");
    let file = common::repo().join("deploy/sweeps/robustness.toml");
    let whole = dir.join("whole");
    common::run_ok(common::rig().arg("sweep").arg(&file).arg("--out").arg(&whole).args(["--jobs", "2"]));
    let rig = env!("CARGO_BIN_EXE_rig");
    let script = format!(
        "printf '%s\\n' 0 1 2 3 | xargs -P 4 -I K {rig} sweep {} --shard K/4 --jobs 1 --out {}/shard-K",
        file.display(),
        dir.display()
    );
    common::run_ok(std::process::Command::new("sh").arg("-c").arg(&script));
    let shard = |k: usize| dir.join(format!("shard-{k}"));
    let rows = |p: &Path| std::fs::read_to_string(p.join("results.csv")).unwrap().lines().count() - 1;
    let per: Vec<usize> = (0..4).map(|k| rows(&shard(k))).collect();
    assert_eq!(per.iter().sum::<usize>(), rows(&whole), "the shards split the cells: {per:?}");
    assert!(per.iter().all(|&n| n > 0), "{per:?}");
    let merged = dir.join("merged");
    common::run_ok(common::rig().args(["sweep", "merge"]).arg(&merged).args((0..4).map(shard)));
    let (a, b) =
        (std::fs::read(whole.join("results.csv")).unwrap(), std::fs::read(merged.join("results.csv")).unwrap());
    assert!(a == b, "merged results.csv differs from the unsharded one");
    assert!(merged.join("verdict.png").is_file() && merged.join("summary.md").is_file());
    let md = std::fs::read_to_string(merged.join("summary.md")).unwrap();
    assert!(md.contains("cells (merged from 4 shards)") && !md.contains("run now"), "{md}");

    let refused = |dirs: &[PathBuf], want: &str| {
        let o = common::rig().args(["sweep", "merge"]).arg(dir.join("refused")).args(dirs).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(want), "{dirs:?}: missing {want:?} in {err}");
    };
    refused(&[shard(0), shard(1), shard(3)], "shard 2/4 of the sweep");
    refused(&[shard(0), shard(1), shard(1), shard(2), shard(3)], "are both shard 1/4: the shards overlap");
    refused(std::slice::from_ref(&whole), "no shard of a sweep");
    // OUT among its inputs: refused before anything is written, the shard left whole.
    let before = std::fs::read(shard(1).join("results.csv")).unwrap();
    let o = common::rig().args(["sweep", "merge"]).arg(shard(1)).args((0..4).map(shard)).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("is one of the shards it merges"), "{err}");
    assert!(std::fs::read(shard(1).join("results.csv")).unwrap() == before, "the shard's results.csv was written over");
    // A shard cut short (a killed job) is named, with how many of its cells it has.
    let cut = dir.join("shard-cut");
    std::fs::create_dir_all(&cut).unwrap();
    for f in ["shard.toml", "sweep.toml"] {
        std::fs::copy(shard(2).join(f), cut.join(f)).unwrap();
    }
    let text = std::fs::read_to_string(shard(2).join("results.csv")).unwrap();
    let kept: Vec<&str> = text.lines().take(4).collect();
    std::fs::write(cut.join("results.csv"), kept.join("\n") + "\n").unwrap();
    refused(&[shard(0), shard(1), cut.clone(), shard(3)], &format!("has 3 of its {} cells", per[2]));
    // A shard whose results.csv is garbage: named, with what to do (merge takes no --restart).
    std::fs::write(cut.join("results.csv"), "garbage\n").unwrap();
    refused(
        &[shard(0), shard(1), cut.clone(), shard(3)],
        "not the results of `rig sweep` (its header differs): it is no shard",
    );
    // Another sweep's shard.
    let other = sweep_file(&dir, "other.toml", "[axes]\ncontroller = [\"kanayama\"]\n");
    common::run_ok(common::rig().arg("sweep").arg(&other).args(["--shard", "1/4", "--out"]).arg(dir.join("other")));
    refused(&[shard(0), dir.join("other"), shard(2), shard(3)], "is a shard of another sweep");
    // The Slurm array job: the array index is K, N is given (a resubmitted single index
    // is still shard K of N); an index beyond N is refused.
    let fake = dir.join("fake-rig");
    std::fs::write(&fake, "#!/bin/sh\necho \"$@\"\n").unwrap();
    std::fs::set_permissions(&fake, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let sbatch = |index: &str, n: &str| {
        std::process::Command::new("bash")
            .arg(common::repo().join("deploy/sweeps/slurm.sbatch"))
            .args(["sweep.toml", "out", n])
            .env("RIG", &fake)
            .env("SLURM_ARRAY_TASK_ID", index)
            .env("SLURM_ARRAY_TASK_MIN", index)
            .env("SLURM_ARRAY_TASK_COUNT", "1")
            .env("SLURM_CPUS_PER_TASK", "2")
            .output()
            .unwrap()
    };
    let o = sbatch("5", "16");
    assert_eq!(String::from_utf8_lossy(&o.stdout).trim(), "sweep sweep.toml --shard 5/16 --jobs 2 --out out/shard-5");
    let o = sbatch("16", "16");
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("array index 16 is no shard of 16"));
    // A bad --shard is a usage error that names the value and the form.
    for bad in ["4/4", "-1/3", "+1/2", "1/-2"] {
        let o = common::rig().arg("sweep").arg(&file).args(["--shard", bad]).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{bad}: {err}");
        assert!(err.contains(&format!("{bad:?}: must be K/N with integers 0 ≤ K < N")), "{bad}: {err}");
    }
}

/// The Kubernetes Job as shipped: the merge's override is a whole Pod object (with its
/// apiVersion, which `kubectl run --overrides` needs), no image is pulled afresh for
/// `:latest`, and the shards' N is the Job's completions.
#[test]
fn the_kubernetes_job_names_what_kubectl_needs() {
    let text = std::fs::read_to_string(common::repo().join("deploy/sweeps/k8s-job.yaml")).unwrap();
    let start = text.find("--overrides='").expect("the merge's override") + "--overrides='".len();
    let end = start + text[start..].find('\'').unwrap();
    let pod: serde_json::Value = serde_json::from_str(&text[start..end]).expect("the override is JSON");
    assert_eq!(pod["apiVersion"], "v1");
    let merge = &pod["spec"]["containers"][0];
    assert_eq!(merge["imagePullPolicy"], "IfNotPresent");
    assert!(merge["command"][2].as_str().unwrap().starts_with("rig sweep merge "), "{merge}");
    assert!(text.contains("          imagePullPolicy: IfNotPresent\n"), "the shards' container");
    assert!(text.contains("ReadWriteMany"), "the claim's access mode is said");
    let completions = text.lines().find_map(|l| l.trim().strip_prefix("completions: ")).unwrap();
    assert!(text.contains(&format!("--shard \"$JOB_COMPLETION_INDEX/{completions}\"")), "N is the completions");
}

/// A shipped sweep file runs from any directory, found where the defaults are (here the
/// binary's embedded copy), as a scenario is.
#[test]
fn a_shipped_sweep_file_is_found_from_an_empty_directory() {
    let dir = common::scratch("sweep-shipped");
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let cache = dir.join("cache");
    let o = common::rig()
        .current_dir(&empty)
        .env("XDG_CACHE_HOME", &cache)
        .env("RIG_CONFIG_DIR", dir.join("none"))
        .args(["sweep", "deploy/sweeps/limits.toml", "--shard", "0/1000", "--jobs", "1", "--out"])
        .arg(dir.join("out"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(dir.join("out/results.csv")).unwrap();
    assert!(csv.lines().count() >= 2, "{csv}");
}

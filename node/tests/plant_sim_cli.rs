//! The plant-sim binary rejects a bad scenario with the file, the key and the range.

use std::process::Command;

fn paper() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/scenarios/paper.toml")).unwrap()
}

fn run_with(name: &str, text: &str) -> (bool, String, std::path::PathBuf) {
    let dir = std::env::temp_dir().join(format!("plant-sim-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("scenario.toml");
    std::fs::write(&file, text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_plant-sim")).arg("--scenario").arg(&file).output().unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned(), file)
}

#[test]
fn bad_plant_value_names_file_key_and_range() {
    let text = paper()
        .replace("wheel_radius_m = 0.15 ", "wheel_radius_m = -0.15 ")
        .replace("motor_time_constant_s = 0.0", "motor_time_constant_s = 99.0");
    let (ok, err, file) = run_with("bad", &text);
    assert!(!ok);
    assert!(err.contains(&format!("invalid configuration in {}", file.display())), "{err}");
    assert!(err.contains("`plant.wheel_radius_m` = -0.15: must be in [0.001, 10]"), "{err}");
    assert!(err.contains("`plant.motor_time_constant_s` = 99: must be in [0, 10]"), "{err}");
}

#[test]
fn missing_key_names_file_and_key() {
    let text: String = paper().lines().filter(|l| !l.starts_with("half_track_m")).collect::<Vec<_>>().join("\n");
    let (ok, err, file) = run_with("missing", &text);
    assert!(!ok);
    assert!(err.contains(&file.display().to_string()) && err.contains("missing field `half_track_m`"), "{err}");
}

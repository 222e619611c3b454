//! The controller binary rejects a bad scenario with the file, the key and the range.

use std::process::Command;

#[test]
fn bad_controller_value_names_file_key_and_range() {
    let dir = std::env::temp_dir().join(format!("controller-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let paper =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/scenarios/paper.toml")).unwrap();
    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        paper.replace("alpha = [0.5, 0.5]", "alpha = [0.5, 1.5]").replace("g_min = 0.1 ", "g_min = 0.0 "),
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_controller"))
        .args(["--kind", "conventional", "--scenario"])
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&format!("invalid configuration in {}", bad.display())), "{err}");
    assert!(err.contains("`controller.alpha[1]` = 1.5: must be in (0, 1)"), "{err}");
    assert!(err.contains("`controller.g_min` = 0: must be in [0.000001, 1]"), "{err}");
}

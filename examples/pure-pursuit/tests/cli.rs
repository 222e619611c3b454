//! The example as a user first meets it: run by hand, outside `rig`, it says what it
//! needs instead of failing obscurely; with a bad flag, which flag. (Its tracking is
//! tested through `rig sim --controller-cmd` in the rig's tests/own_controller.rs.)

use std::process::Command;

#[test]
fn outside_a_run_it_names_the_missing_variable_and_bad_flags_are_refused() {
    let out = Command::new(env!("CARGO_BIN_EXE_pure-pursuit"))
        .env_remove("RIG_CONTROL_PERIOD_S")
        .env_remove("RIG_ZENOH_CONFIG")
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(said.contains("RIG_CONTROL_PERIOD_S is not set") && said.contains("--controller-cmd"), "{said}");
    let out = Command::new(env!("CARGO_BIN_EXE_pure-pursuit")).args(["--lookahead-s", "0"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--lookahead-s must be > 0"));
}

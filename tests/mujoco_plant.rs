//! MuJoCo as the plant (python/examples/mujoco_plant.py through `--plant-cmd`), checked
//! against plant-sim: in the no-slip limit it follows plant-sim's kinematic robot
//! within a measured bound, two lockstep runs through it are byte-identical, and with
//! the motors and tyres of a real robot of this size the paper's fuzzy law, which
//! plant-sim's robot follows, diverges (docs/src/plant.md, "MuJoCo as the plant").

mod common;

use common::*;
use std::path::{Path, PathBuf};
use std::process::Output;

/// The paper scenario with `section` appended, in `dir` (its fuzzy table named by an
/// absolute path).
fn scenario(dir: &Path, name: &str, section: &str) -> PathBuf {
    let paper = std::fs::read_to_string(repo().join("deploy/scenarios/paper.toml")).unwrap();
    let table = repo().join("deploy/fuzzy/table1.toml").display().to_string();
    let text = paper.replace("\"../fuzzy/table1.toml\"", &format!("{table:?}")) + section;
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

/// `rig sim --controller KIND --scenario S` into `out`, through MuJoCo if `mujoco`.
fn sim(kind: &str, scenario: &Path, mujoco: bool, out: &Path, robot: &str) -> Output {
    let mut c = rig();
    c.args(["sim", "--controller", kind, "--robot", robot, "--scenario"]).arg(scenario).arg("--out").arg(out);
    if mujoco {
        let line =
            format!("{} {}", python_with_mujoco().display(), repo().join("python/examples/mujoco_plant.py").display());
        c.args(["--plant-cmd", &line]);
    }
    c.output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

fn trace(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("trace.csv")).unwrap()
}

/// The largest and the RMS distance between the two traces' positions of P.
fn position_difference(a: &str, b: &str) -> (f64, f64) {
    let (xa, ya, xb, yb) = (column(a, "x"), column(a, "y"), column(b, "x"), column(b, "y"));
    assert_eq!(xa.len(), xb.len(), "the same steps");
    let d: Vec<f64> = (0..xa.len()).map(|i| (xa[i] - xb[i]).hypot(ya[i] - yb[i])).collect();
    let rms = (d.iter().map(|v| v * v).sum::<f64>() / d.len() as f64).sqrt();
    (d.iter().copied().fold(0.0, f64::max), rms)
}

/// The no-slip limit: tyres that grip far past any force the laws ask for (the paper's
/// laws ask a wheel for up to 2300 m/s² of surface acceleration in their first steps),
/// motors with torque to spare, a stiff velocity servo and a fine timestep.
const NO_SLIP: &str = "
[plant.mujoco]
chassis_mass_kg = 40.0
wheel_mass_kg = 2.0
torque_limit_n_m = 100000.0
velocity_gain_n_m_s = 5000.0
friction = 300.0
timestep_s = 0.0001
";

#[test]
fn mujoco_in_the_no_slip_limit_follows_plant_sim_within_its_bound_and_repeats_itself_byte_for_byte() {
    let dir = scratch("mujoco-no-slip");
    let s = scenario(&dir, "no-slip", NO_SLIP);
    for kind in ["fuzzy", "conventional"] {
        let (mine, theirs) = (dir.join(format!("{kind}-mujoco")), dir.join(format!("{kind}-plant-sim")));
        let o = sim(kind, &s, true, &mine, &format!("mj-{kind}"));
        assert!(o.status.success(), "{kind} through MuJoCo: {}", stderr(&o));
        let o = sim(kind, &s, false, &theirs, &format!("mj-{kind}-sim"));
        assert!(o.status.success(), "{kind} through plant-sim: {}", stderr(&o));
        assert_eq!(summary(&mine)["verdict"]["outcome"], "tracked", "{kind}");
        // Measured here: fuzzy 0.23 m at most, 0.039 m RMS; conventional 0.44 m and
        // 0.079 m. Both peak in the first 0.2 s, where the kinematic robot takes the
        // laws' steps of wheel speed at once and MuJoCo's wheels follow their servo
        // (velocity gain over the wheel and robot inertia: milliseconds), the error
        // that adds up while the robot is 1 m off the reference; the laws then bring
        // both robots onto the same circle. The bound is about the larger, with room.
        let (max_m, rms_m) = position_difference(&trace(&mine), &trace(&theirs));
        eprintln!("{kind}: |MuJoCo − plant-sim| position {max_m:.4} m at most, {rms_m:.4} m RMS");
        assert!(max_m <= 0.6 && rms_m <= 0.12, "{kind}: MuJoCo departs from plant-sim by {max_m} m (RMS {rms_m} m)");
        // Not a trace equal to plant-sim's: the engine is another robot.
        assert!(max_m > 1e-6, "{kind}: MuJoCo's trace is plant-sim's: was it the plant?");
        if kind == "conventional" {
            // Deterministic on one machine: a second lockstep run, byte for byte.
            let again = dir.join("conventional-mujoco-again");
            let o = sim(kind, &s, true, &again, "mj-again");
            assert!(o.status.success(), "{}", stderr(&o));
            assert!(trace(&again) == trace(&mine), "two lockstep runs through MuJoCo differ");
        }
    }
}

#[test]
fn with_a_real_robots_motors_and_tyres_the_paper_fuzzy_law_diverges_where_the_kinematic_robot_tracks_it() {
    let dir = scratch("mujoco-real");
    // The MuJoCo plant's defaults: 40 kg, 20 N·m a motor, tyres with friction 0.8.
    let s = scenario(&dir, "paper", "");
    let (mine, theirs) = (dir.join("mujoco"), dir.join("plant-sim"));
    let o = sim("fuzzy", &s, true, &mine, "mj-real");
    assert_eq!(o.status.code(), Some(3), "diverged is exit status 3: {}", stderr(&o));
    let v = &summary(&mine)["verdict"];
    assert_eq!(v["outcome"], "diverged", "{v:#}");
    assert_eq!(v["crossing"]["bound"], "safety.max_wheel_speed_rad_s", "{v:#}");
    let o = sim("fuzzy", &s, false, &theirs, "mj-real-sim");
    assert!(o.status.success(), "plant-sim's kinematic robot tracks it: {}", stderr(&o));
    let log = std::fs::read_to_string(mine.join("plant.log")).unwrap();
    assert!(log.contains("rig_plant: ready"), "{log}");
}

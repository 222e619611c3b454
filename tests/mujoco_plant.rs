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

#[test]
fn mujocos_own_contacts_carry_the_scenarios_tyre_friction_and_a_frictionless_caster() {
    // MuJoCo gives a contact the larger of its two geoms' frictions: asked of MuJoCo
    // itself, once the robot rests on the floor, each tyre contact must have the
    // scenario's friction (not the floor's) and the caster's none (condim 1).
    let script = r#"
import sys, tomllib, mujoco
sys.path[:0] = [sys.argv[1] + "/python/examples", sys.argv[1] + "/python"]
import mujoco_plant
sc = tomllib.load(open(sys.argv[1] + "/deploy/scenarios/paper.toml", "rb"))
for mu in (0.4, 0.8, 300.0):
    sc["plant"]["mujoco"] = {"friction": mu}
    r = mujoco_plant.MujocoRobot()
    r.reset(sc)
    for _ in range(200):
        mujoco.mj_step(r.model, r.data)
    for c in r.data.contact[: r.data.ncon]:
        names = {r.model.geom(g).name for g in c.geom}
        print(mu, "caster" if "caster" in names else "tyre", int(c.dim), repr(float(c.friction[0])))
"#;
    let o = std::process::Command::new(python_with_mujoco()).args(["-c", script]).arg(repo()).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    for mu in ["0.4", "0.8", "300.0"] {
        let lines: Vec<Vec<&str>> =
            out.lines().map(|l| l.split(' ').collect::<Vec<_>>()).filter(|f| f[0] == mu).collect();
        let tyres: Vec<&Vec<&str>> = lines.iter().filter(|f| f[1] == "tyre").collect();
        assert!(!tyres.is_empty(), "no tyre on the floor at friction {mu}:\n{out}");
        for f in tyres {
            assert_eq!((f[2], f[3]), ("3", mu), "a tyre contact at friction {mu}:\n{out}");
        }
        assert!(lines.iter().any(|f| f[1] == "caster" && f[2] == "1"), "the caster's contact is frictionless:\n{out}");
    }
}

/// The paper scenario on the straight line of deploy/sweeps/limits.toml (2 m/s, from
/// 0.5 m beside it), with `section` appended.
fn line_scenario(dir: &Path, name: &str, section: &str) -> PathBuf {
    let line = "
[reference]
profile = \"line\"
v_m_s = 2.0
start = { x_m = 0.0, y_m = 0.0, theta_rad = 0.0 }
";
    let paper = std::fs::read_to_string(repo().join("deploy/scenarios/paper.toml")).unwrap();
    let start = paper.find("[reference]").unwrap();
    let end = start + paper[start..].find("[controller]").unwrap();
    let text = format!("{}{line}\n{}", &paper[..start], &paper[end..]).replace(
        "start = { x_m = 2.0, y_m = -1.0, theta_rad = 1.5707963267948966 }",
        "start = { x_m = 0.0, y_m = -0.5, theta_rad = 0.0 }",
    );
    let table = repo().join("deploy/fuzzy/table1.toml").display().to_string();
    let text = text.replace("\"../fuzzy/table1.toml\"", &format!("{table:?}")) + section;
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn on_the_line_the_unlimited_fuzzy_law_diverges_and_with_the_motors_limits_it_stays_bounded_within_them() {
    let dir = scratch("mujoco-line");
    // The MuJoCo plant's defaults (20 N·m, friction 0.8); the limited run's controller
    // and drives at the motor's 30 rad/s, and its acceleration of 40 rad/s² (20 N·m on a
    // 44 kg robot of 0.15 m wheels is 6 m/s² at the floor; the tyres grip about as much).
    let free = line_scenario(&dir, "free", "");
    let limited = line_scenario(
        &dir,
        "limited",
        "\n[controller.limits]\nwheel_speed_limit_rad_s = 30.0\nwheel_accel_limit_rad_s2 = 40.0\nsaturation = \"scale\"\n",
    );
    let limited_text = std::fs::read_to_string(&limited)
        .unwrap()
        .replace("wheel_speed_limit_rad_s = inf", "wheel_speed_limit_rad_s = 30.0");
    std::fs::write(&limited, limited_text).unwrap();
    let (a, b) = (dir.join("free"), dir.join("limited"));
    let o = sim("fuzzy", &free, true, &a, "mj-line-free");
    assert_eq!(o.status.code(), Some(3), "diverged is exit status 3: {}", stderr(&o));
    let v = &summary(&a)["verdict"];
    assert_eq!(
        (v["outcome"].as_str(), v["crossing"]["bound"].as_str()),
        (Some("diverged"), Some("safety.max_wheel_speed_rad_s")),
        "{v:#}"
    );
    let o = sim("fuzzy", &limited, true, &b, "mj-line-limited");
    assert_eq!(o.status.code(), Some(5), "off_track is exit status 5: {}", stderr(&o));
    let s = summary(&b);
    let v = &s["verdict"];
    assert_eq!(
        (v["outcome"].as_str(), v["crossing"]["bound"].as_str()),
        (Some("off_track"), Some("verdict.position_tolerance_m")),
        "{v:#}"
    );
    // Within the limits the whole run: no wheel asked past 30 rad/s, the robot within
    // the 5 m bound to the end.
    let t = trace(&b);
    for c in ["omega_1", "omega_2"] {
        let worst = column(&t, c).iter().fold(0.0f64, |m, w| m.max(w.abs()));
        assert!(worst <= 30.0, "{c} reached {worst} rad/s");
    }
    let (xe, ye) = (column(&t, "x_e"), column(&t, "y_e"));
    assert_eq!(xe.len(), 5000, "the whole run");
    let far = (0..xe.len()).map(|i| xe[i].hypot(ye[i])).fold(0.0, f64::max);
    assert!(far < 5.0, "{far} m from the reference");
    // rig report reads both runs (the figure of docs/src/plant.md's two traces).
    run_ok(rig().arg("report").arg(&a).arg(&b).arg("--out").arg(dir.join("report")));
    assert!(dir.join("report/fig2_errors.png").is_file());
}

//! The ROS 2 adapter against an implementation of ROS 2's side that is not ours: the
//! `rosbags` package (ROS 2 Jazzy's message definitions, CDR and RIHS01 hashes),
//! through tests/ros2_check.py.
//!
//! - Offline: rosbags decodes the adapter's Odometry, TFMessage and JointState field
//!   for field, its type hashes are rosbags', and Twists rosbags serialised decode
//!   here into model (2)'s wheel speeds.
//! - Live: a Zenoh peer standing in for a ROS 2 machine on rmw_zenoh publishes a
//!   rosbags Twist on /<robot>/cmd_vel; ros2-bridge drives a lockstep plant-sim
//!   (`--accept-teleop`) with it, and the odometry the peer receives shows the robot
//!   turning as model (2) says.
//! - As the controller: `rig sim --controller ros2` starts ros2-bridge `--as-controller`,
//!   the peer's cmd_vel answers every state, and the rig judges the run.

mod common;

use common::*;
use proto::{ClockKind, Header, Pose, RobotState, Role, SenderId, WheelSpeeds};
use ros2_bridge::msg::{self, Time};
use ros2_bridge::rmw::{RosType, TYPES};
use ros2_bridge::{Odom, OdomFrames, Teleop};
use std::process::{Command, Stdio};
use std::time::Duration;

/// The paper's geometry (deploy/scenarios/paper.toml [plant]).
const GEOMETRY: kinematics::Geometry =
    kinematics::Geometry { wheel_radius_m: 0.15, half_track_m: 0.75, p_offset_m: 0.3 };

fn state(seq: u64, stamp_ns: u64) -> RobotState {
    RobotState {
        header: Header { seq, stamp_ns, clock: ClockKind::Sim, sender: SenderId { role: Role::PlantSim, instance: 1 } },
        pose: Pose { x_m: 1.0, y_m: -2.0, theta_rad: 0.7 },
        wheels: WheelSpeeds { right_rad_s: 3.0, left_rad_s: 1.0 },
    }
}

fn write<M: msg::RosMessage>(dir: &std::path::Path, m: &M) {
    let stem = M::TYPE.replace('/', "__");
    std::fs::write(dir.join(format!("{stem}.cdr")), msg::encode(m)).unwrap();
    std::fs::write(dir.join(format!("{stem}.json")), serde_json::to_string(m).unwrap()).unwrap();
}

#[test]
fn rosbags_reads_the_adapters_messages_and_its_twists_become_model_2_wheel_speeds() {
    let dir = scratch("ros2-offline");
    let types: Vec<_> =
        TYPES.iter().map(|t| serde_json::json!({ "name": t.name, "hash": t.hash, "dds_name": t.dds_name() })).collect();
    std::fs::write(dir.join("types.json"), serde_json::to_string(&types).unwrap()).unwrap();
    let mut odom = Odom::new(GEOMETRY, OdomFrames::default());
    let stamp = Time { sec: 1_797_303_481, nanosec: 123_456_789 };
    let o = odom.odometry(&state(5, 0), stamp);
    // Eq. (3): v = r(ω1+ω2)/2 = 0.3, ω = r(ω1−ω2)/(2R) = 0.2; P's lateral speed −dω.
    let t = o.twist.twist;
    assert!((t.linear.x - 0.3).abs() < 1e-12 && (t.angular.z - 0.2).abs() < 1e-12, "{t:?}");
    assert!((t.linear.y + 0.06).abs() < 1e-12, "{t:?}");
    write(&dir, &o);
    write(&dir, &odom.tf(&state(5, 0), stamp));
    odom.joint_state(&state(5, 0), stamp);
    let joints = odom.joint_state(&state(6, 500_000_000), stamp); // 0.5 s later: 1.5 and 0.5 rad
    assert_eq!(joints.position, [1.5, 0.5]);
    write(&dir, &joints);

    let out = Command::new(python_with_mcap())
        .arg(repo().join("tests/ros2_check.py"))
        .arg("offline")
        .arg(&dir)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{said}{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_str(said.trim()).unwrap();
    assert_eq!(report["messages_checked"], 3, "{report}");
    assert_eq!(report["types"], 5, "{report}");

    // Twists serialised by rosbags: 0.3 m/s, 0.6 rad/s give ω1 = (0.3 + 0.75·0.6)/0.15 = 5,
    // ω2 = (0.3 − 0.45)/0.15 = −1.
    let teleop = Teleop::new(GEOMETRY, 1000.0);
    let twist: msg::Twist =
        msg::decode(&std::fs::read(dir.join("rosbags_geometry_msgs__msg__Twist.cdr")).unwrap()).unwrap();
    let stamped: msg::TwistStamped =
        msg::decode(&std::fs::read(dir.join("rosbags_geometry_msgs__msg__TwistStamped.cdr")).unwrap()).unwrap();
    assert_eq!((stamped.header.stamp, stamped.header.frame_id.as_str()), (Time { sec: 12, nanosec: 34 }, "base_link"));
    for t in [twist, stamped.twist] {
        let w = teleop.drive(&t).unwrap().wheels;
        assert!((w.right_rad_s - 5.0).abs() < 1e-12 && (w.left_rad_s + 1.0).abs() < 1e-12, "{w:?}");
    }
    assert_eq!(RosType::of::<msg::Twist>().dds_name(), "geometry_msgs::msg::dds_::Twist_");
    // Malformed CDR is an error, not a panic.
    assert!(msg::decode::<msg::Odometry>(&[0, 1, 0, 0, 9]).is_err());
    assert!(msg::decode::<msg::Twist>(&[7, 7, 0, 0]).is_err());
}

#[test]
fn a_rosbags_twist_over_zenoh_drives_the_plant_sim_robot_as_model_2_says() {
    let dir = scratch("ros2-live");
    let robot = format!("ros{}", std::process::id());
    let (ros_port, rig_port) = (free_port(), free_port());
    let (v, w) = (0.3, 0.6);
    let mut procs = Procs::new(&dir);
    let mut peer = Command::new(python_with_mcap());
    peer.arg(repo().join("tests/ros2_check.py"))
        .args(["live", "--listen", &format!("tcp/127.0.0.1:{ros_port}"), "--robot", &robot])
        .args(["--v", &v.to_string(), "--w", &w.to_string(), "--seconds", "90", "--odoms", "3000"])
        .stdout(Stdio::piped());
    let peer = peer.spawn().unwrap();
    let rig_endpoint = format!("tcp/127.0.0.1:{rig_port}");
    let mut plant = Command::new(sibling_binary("plant-sim"));
    plant.args(["--robot", &robot, "--accept-teleop", "--insecure", "--listen", &rig_endpoint]);
    procs.spawn("plant-sim", &mut plant);
    procs.wait_for_log("plant-sim", "plant-sim ready", Duration::from_secs(60));
    let mut bridge = Command::new(sibling_binary("ros2-bridge"));
    bridge
        .args(["--robot", &robot, "--hold-twist", "--insecure", "--connect", &rig_endpoint])
        .args(["--ros-connect", &format!("tcp/127.0.0.1:{ros_port}")]);
    procs.spawn("ros2-bridge", &mut bridge);

    let out = peer.wait_with_output().unwrap();
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "the ROS 2 peer failed: {said}\n{}", procs.log("ros2-bridge"));
    let report: serde_json::Value = serde_json::from_str(said.trim()).unwrap();
    assert!(procs.wait("plant-sim", Duration::from_secs(60)).success(), "{}", procs.log("plant-sim"));
    assert!(procs.log("plant-sim").contains("lockstep run ended steps=5000"), "{}", procs.log("plant-sim"));

    // The graph: the node, its odometry publisher and its cmd_vel subscription.
    let tokens: Vec<&str> = report["tokens"].as_array().unwrap().iter().map(|t| t.as_str().unwrap()).collect();
    let has = |kind: &str, topic: &str, ty: &str| {
        tokens.iter().any(|t| t.contains(&format!("/{kind}/")) && t.contains(topic) && t.contains(ty))
    };
    assert!(tokens.iter().any(|t| t.contains("/NN/")), "{tokens:?}");
    assert!(has("MP", &format!("%{robot}%odom"), "nav_msgs::msg::dds_::Odometry_"), "{tokens:?}");
    assert!(has("MP", "%tf/", "tf2_msgs::msg::dds_::TFMessage_"), "{tokens:?}");
    assert!(has("MS", &format!("%{robot}%cmd_vel"), "geometry_msgs::msg::dds_::Twist_"), "{tokens:?}");
    assert_eq!(report["attachment_seqs_increasing"], true, "{report}");

    // The robot as ROS 2 saw it: once driven, its twist is the one sent, and from state
    // to state (1 ms in lockstep) it turns at ω and P moves at √(v² + (dω)²) (model (2)).
    let odoms = report["odoms"].as_array().unwrap();
    assert!(odoms.len() >= 1000, "{} odometry messages", odoms.len());
    assert!(odoms.iter().all(|o| o["frame"] == "odom" && o["child"] == "base_link"));
    let f = |o: &serde_json::Value, k: &str| o[k].as_f64().unwrap();
    let driven: Vec<_> = odoms.iter().filter(|o| (f(o, "vx") - v).abs() < 1e-9).collect();
    assert!(driven.len() >= 1000, "{} of {} odometry messages at the twist's speed", driven.len(), odoms.len());
    let d = GEOMETRY.p_offset_m;
    for o in &driven {
        assert!((f(o, "wz") - w).abs() < 1e-9 && (f(o, "vy") + d * w).abs() < 1e-9, "{o}");
    }
    let (mut turn, mut speed) = (Vec::new(), Vec::new());
    for pair in driven.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        let step = ((f(b, "x") - f(a, "x")).powi(2) + (f(b, "y") - f(a, "y")).powi(2)).sqrt();
        if step > 0.0 {
            let dyaw = (f(b, "yaw") - f(a, "yaw") + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
                - std::f64::consts::PI;
            turn.push(dyaw / 1e-3);
            speed.push(step / 1e-3);
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    assert!(turn.len() >= 500, "{} steps", turn.len());
    let (turn, speed) = (median(&mut turn), median(&mut speed));
    assert!((turn - w).abs() < 1e-6, "turn rate {turn} rad/s, twist {w}");
    let p_speed = (v * v + (d * w).powi(2)).sqrt();
    assert!((speed - p_speed).abs() < 1e-6, "P's speed {speed} m/s, model (2) {p_speed}");
}

#[test]
fn a_ros2_nodes_cmd_vel_is_the_controller_of_rig_sim_and_gets_the_rigs_verdict() {
    let dir = scratch("ros2-controller");
    let robot = format!("rosc{}", std::process::id());
    let ros_port = free_port();
    // The stand-in ROS 2 node sends the reference's own twist (v_r, ω_r): open loop,
    // from the paper's initial error of 1 m it never converges.
    let (v, w) = (2.0, 1.0);
    let mut peer = Command::new(python_with_mcap());
    peer.arg(repo().join("tests/ros2_check.py"))
        .args(["live", "--listen", &format!("tcp/127.0.0.1:{ros_port}"), "--robot", &robot])
        .args(["--v", &v.to_string(), "--w", &w.to_string(), "--seconds", "90", "--odoms", "5000"])
        .stdout(Stdio::piped());
    let peer = peer.spawn().unwrap();
    let out = dir.join("run");
    let ros = format!("tcp/127.0.0.1:{ros_port}");
    let o = rig()
        .args(["sim", "--controller", "ros2", "--ros-connect", &ros, "--robot", &robot, "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&o.stderr);
    let said = peer.wait_with_output().unwrap();
    assert!(said.status.success(), "the ROS 2 peer failed: {}", String::from_utf8_lossy(&said.stdout));
    // Every state answered through the bridge (which declares itself once the node's
    // first twist came), judged by the rig: bounded, never on track.
    assert_eq!(o.status.code(), Some(i32::from(rig::run::verdict::EXIT_OFF_TRACK)), "{log}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(
        (&s["verdict"]["outcome"], &s["controller"], &s["steps"]),
        (&"off_track".into(), &"ros2".into(), &5000.into())
    );
    assert!(s["controller_binary"].as_str().unwrap().ends_with("ros2-bridge"), "{s:#}");
    // The wheels are eq. (3) inverted with the nominal r, R of
    // the scenario's [controller.kanayama] (0.15 m, 0.75 m), not the plant's.
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let (w1, w2) = (column(&trace, "omega_1"), column(&trace, "omega_2"));
    let driven: Vec<usize> = (0..w1.len()).filter(|&i| w1[i] != 0.0).collect();
    assert_eq!(driven.len(), 5000, "every step driven by the twist");
    let (r, half) = (0.15, 0.75);
    for &i in &driven {
        assert!((w1[i] - (v + half * w) / r).abs() < 1e-9 && (w2[i] - (v - half * w) / r).abs() < 1e-9, "step {i}");
    }
}

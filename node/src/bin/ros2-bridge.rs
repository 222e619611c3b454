//! `ros2-bridge`: the rig as ROS 2 sees a robot, over Zenoh (docs/src/ros2.md).
//!
//! Two Zenoh sessions: the rig's (its own identity, `teleop`, which may read the
//! robot and put on the teleop key only) and ROS 2's (rmw_zenoh's router, by
//! default `tcp/127.0.0.1:7447`). Each robot state goes out as
//! `nav_msgs/msg/Odometry` on `/<robot>/odom`, `tf2_msgs/msg/TFMessage` on `/tf` and
//! `sensor_msgs/msg/JointState` on `/<robot>/joint_states`; twists on
//! `/<robot>/cmd_vel` (`geometry_msgs/msg/Twist` or `TwistStamped`) become wheel
//! commands on the teleop key, each answering a state, which plant-sim
//! (`--accept-teleop`) and can-bridge (`accept_teleop = true`) heed only when told to.

use anyhow::Context;
use clap::Parser;
use proto::keys::Keys;
use proto::{RobotState, Role, SenderId, Topic, WheelCommand};
use rig_node::{monotonic_header, open_session, shutdown_signal, wall_ns, CallbackSub, Pub, ZenohArgs};
use ros2_bridge::msg::{self, RosMessage, Time, Twist, TwistStamped};
use ros2_bridge::rmw::{self, Attachment, EntityKind, Mapping, RosType, TopicName};
use ros2_bridge::{Odom, OdomFrames, Teleop, TeleopLoop};
use std::path::PathBuf;
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::{Arc, Mutex};
use zenoh::Wait;

/// ROS 2 adapter of the wheel-robot HIL rig: odometry, TF and joint states out, cmd_vel in.
#[derive(Debug, Parser)]
#[command(name = "ros2-bridge", version)]
struct Args {
    /// Robot name in the rig's keys, and the ROS namespace of its topics (/<robot>/odom).
    #[arg(long, default_value = proto::keys::DEFAULT_ROBOT)]
    robot: String,
    /// Scenario whose [plant] geometry turns twists into wheel speeds (model (2)
    /// inverted), and whose wheel speed limits ([plant], [safety]) bound them.
    #[arg(long, default_value_os_t = rig_node::config::default_path("scenarios/paper.toml"))]
    scenario: PathBuf,
    /// How ROS 2 is reached: rmw_zenoh (ROS 2 Jazzy with rmw_zenoh_cpp) or
    /// zenoh-bridge-ros2dds (a DDS ROS 2 behind that bridge).
    #[arg(long, value_enum, default_value = "rmw-zenoh")]
    mapping: MappingArg,
    /// ROS_DOMAIN_ID (rmw_zenoh's first key segment).
    #[arg(long, env = "ROS_DOMAIN_ID", default_value_t = 0)]
    domain_id: u32,
    /// Zenoh endpoint of the ROS 2 side (rmw_zenoh's router, or zenoh-bridge-ros2dds).
    #[arg(long, default_value = "tcp/127.0.0.1:7447", value_name = "ENDPOINT")]
    ros_connect: Vec<String>,
    /// Zenoh config file of the ROS 2 side instead (JSON5).
    #[arg(long, value_name = "FILE")]
    ros_zenoh_config: Option<PathBuf>,
    /// A twist drives for this long; then the wheels get zero until the next one.
    #[arg(long, default_value_t = 0.5, value_parser = rig_node::number_in(0.01, 60.0))]
    twist_timeout_s: f64,
    /// Hold the last twist however old (a lockstep plant, whose time is simulated).
    #[arg(long)]
    hold_twist: bool,
    /// Read only: publish odometry, never command the wheels.
    #[arg(long)]
    no_teleop: bool,
    /// Be the run's controller (`rig sim --controller ros2`): declare the controller's
    /// liveliness token once the ROS 2 node's first twist came, then answer every
    /// state with a wheel command on the controller's key, with the scenario's nominal
    /// geometry (`[controller]`), not the plant's; run with the controller's identity.
    #[arg(long, conflicts_with = "no_teleop")]
    as_controller: bool,
    /// Instance number in message headers (default: the process id).
    #[arg(long)]
    instance: Option<u32>,
    /// The rig's side.
    #[command(flatten)]
    zenoh: ZenohArgs,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum MappingArg {
    RmwZenoh,
    Ros2dds,
}

/// A ROS 2 publisher on the ROS side: its key, and for rmw_zenoh its attachment.
struct RosPub {
    publisher: zenoh::pubsub::Publisher<'static>,
    rmw: bool,
    seq: AtomicI64,
    gid: [u8; 16],
}

impl RosPub {
    fn put<M: RosMessage>(&self, m: &M) {
        let mut put = self.publisher.put(msg::encode(m));
        if self.rmw {
            let attachment = Attachment {
                sequence_number: self.seq.fetch_add(1, Ordering::Relaxed) + 1,
                source_timestamp_ns: wall_ns() as i64,
                source_gid: self.gid,
            };
            put = put.attachment(attachment.encode().to_vec());
        }
        if let Err(e) = put.wait() {
            tracing::debug!("publishing on {}: {e}", self.publisher.key_expr());
            // closing
        }
    }
}

/// A GID for entity `id` of the session `zid`: 16 bytes, unique per entity.
fn gid(zid: &zenoh::session::ZenohId, id: u32) -> [u8; 16] {
    let mut out = [0u8; 16];
    let z = zid.to_le_bytes();
    out[..12].copy_from_slice(&z[..12]);
    out[12..].copy_from_slice(&id.to_le_bytes());
    out
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    rig_node::init_tracing();
    let args: Args = rig_node::cli::parse();
    let plant = rig_node::config::plant(&args.scenario)?;
    let safety = rig_node::config::safety(&args.scenario)?;
    let keys = Keys::new(&args.robot).context("--robot")?;
    let mapping = match args.mapping {
        MappingArg::RmwZenoh => Mapping::RmwZenoh { domain_id: args.domain_id },
        MappingArg::Ros2dds => Mapping::Ros2Dds,
    };
    let topic = |name: &str| TopicName::new(name).with_context(|| format!("--robot {}", args.robot));
    let (odom_topic, tf_topic) = (topic(&format!("/{}/odom", args.robot))?, topic("/tf")?);
    let (joints_topic, cmd_topic) =
        (topic(&format!("/{}/joint_states", args.robot))?, topic(&format!("/{}/cmd_vel", args.robot))?);

    let rig = rig_node::open_robot_session(&args.zenoh, rig_node::Insecure::Refuse, &keys).await?;
    let ros_args = ZenohArgs {
        zenoh_config: args.ros_zenoh_config.clone(),
        listen: vec![],
        connect: if args.ros_zenoh_config.is_some() { vec![] } else { args.ros_connect.clone() },
        // The ROS 2 side is ROS 2's own network: rmw_zenoh has no access control of
        // ours, and nothing put there moves a wheel but through the teleop key.
        insecure: true,
        ..Default::default()
    };
    let ros = open_session(&ros_args, rig_node::Insecure::Warn).await.context("the ROS 2 side's Zenoh session")?;
    let zid = ros.zid();
    let node = rmw::Node {
        domain_id: args.domain_id,
        zid: zid.to_string(),
        id: 0,
        namespace: String::new(),
        name: format!("{}_rig_bridge", args.robot.replace('-', "_")),
    };
    let rmw_on = matches!(mapping, Mapping::RmwZenoh { .. });
    let mut tokens = Vec::new();
    let mut declare_token = |key: String| -> anyhow::Result<()> {
        if rmw_on {
            let t = ros.liveliness().declare_token(key.clone()).wait().map_err(|e| anyhow::anyhow!("{key}: {e}"))?;
            tokens.push(t);
        }
        Ok(())
    };
    declare_token(node.token())?;
    let mut next_id = 1;
    let mut publisher = |t: &TopicName, ty: RosType, depth: u32| -> anyhow::Result<RosPub> {
        let id = next_id;
        next_id += 1;
        declare_token(node.entity_token(id, EntityKind::Publisher, t, &ty, depth))?;
        let key = rmw::data_key(mapping, t, &ty);
        let publisher = ros.declare_publisher(key.clone()).wait().map_err(|e| anyhow::anyhow!("{key}: {e}"))?;
        Ok(RosPub { publisher, rmw: rmw_on, seq: AtomicI64::new(0), gid: gid(&zid, id) })
    };
    let odom_pub = publisher(&odom_topic, RosType::of::<msg::Odometry>(), 10)?;
    let tf_pub = publisher(&tf_topic, RosType::of::<msg::TfMessage>(), 100)?;
    let joints_pub = publisher(&joints_topic, RosType::of::<msg::JointState>(), 10)?;

    let geometry = plant.plant.geometry;
    let limit = plant.plant.wheel_speed_limit_rad_s.min(safety.max_wheel_speed_rad_s);
    let (role, cmd_topic_key, twist_geometry) = match args.as_controller {
        // The controller knows the nominal robot only (the Kanayama section's r and R).
        true => {
            let c = rig_node::config::controller(&args.scenario, proto::ControllerKind::Kanayama)?;
            let controller::law::Law::Kanayama(k) = &c.law else { unreachable!("the Kanayama kind") };
            let nominal = kinematics::Geometry {
                wheel_radius_m: k.params().nominal_wheel_radius_m,
                half_track_m: k.params().nominal_half_track_m,
                p_offset_m: c.p_offset_m,
            };
            (Role::Controller, Topic::WheelCmd, nominal)
        }
        false => (Role::Teleop, Topic::TeleopCmd, geometry),
    };
    let sender = SenderId { role, instance: args.instance.unwrap_or_else(std::process::id) };
    let timeout = (!args.hold_twist).then(|| (args.twist_timeout_s * 1e9).round() as u64);
    let teleop = Arc::new(Mutex::new(TeleopLoop::new(Teleop::new(twist_geometry, limit), sender, timeout)));
    let commands = Arc::new(Pub::<WheelCommand>::declare(&rig, keys.key(cmd_topic_key)).await?);

    // cmd_vel in, Twist or TwistStamped.
    let mut twist_subs = Vec::new();
    if !args.no_teleop {
        for ty in [RosType::of::<Twist>(), RosType::of::<TwistStamped>()] {
            let id = next_id;
            next_id += 1;
            declare_token(node.entity_token(id, EntityKind::Subscription, &cmd_topic, &ty, 10))?;
            let key = rmw::data_key(mapping, &cmd_topic, &ty);
            // With zenoh-bridge-ros2dds both types share the topic's one key: a payload
            // that is no Twist is read as a TwistStamped.
            let stamped = ty.name == TwistStamped::TYPE;
            let loop_ = teleop.clone();
            let sub = ros
                .declare_subscriber(key.clone())
                .callback(move |sample: zenoh::sample::Sample| {
                    let bytes = sample.payload().to_bytes();
                    let as_stamped = || msg::decode::<TwistStamped>(&bytes).map(|t| t.twist);
                    let twist = match (stamped, rmw_on) {
                        (true, _) => as_stamped(),
                        (false, true) => msg::decode::<Twist>(&bytes),
                        (false, false) => msg::decode::<Twist>(&bytes).or_else(|_| as_stamped()),
                    };
                    match twist {
                        Ok(t) => {
                            if let Err(e) = loop_.lock().expect("teleop lock").on_twist(&t, rig_node::monotonic_ns()) {
                                tracing::warn!("twist refused, wheels to zero: {e}");
                            }
                        }
                        Err(e) => tracing::warn!("cmd_vel sample dropped: {e}"),
                    }
                })
                .await
                .map_err(|e| anyhow::anyhow!("subscribing {key}: {e}"))?;
            twist_subs.push(sub);
            if !rmw_on {
                break; // one key for both types
            }
        }
    }

    // Robot states in: odometry out, and the teleop answer.
    let odom = Arc::new(Mutex::new(Odom::new(geometry, OdomFrames::default())));
    let (loop_, teleop_on, as_controller) = (teleop.clone(), !args.no_teleop, args.as_controller);
    let states = CallbackSub::declare(&rig, keys.state(), move |s: RobotState| {
        if as_controller && !matches!(s.header.sender.role, Role::PlantSim | Role::CanBridge) {
            return;
        }
        if teleop_on {
            let header = monotonic_header(0, sender);
            let mut l = loop_.lock().expect("teleop lock");
            let cmd = if as_controller { Some(l.answer_or_zero(&s, header)) } else { l.answer(&s, header) };
            drop(l);
            if let Some(cmd) = cmd {
                if let Err(e) = commands.put_now(&cmd) {
                    tracing::debug!("{e:#}");
                }
            }
        }
        let stamp = Time::from_ns(wall_ns());
        let mut o = odom.lock().expect("odom lock");
        odom_pub.put(&o.odometry(&s, stamp));
        tf_pub.put(&o.tf(&s, stamp));
        joints_pub.put(&o.joint_state(&s, stamp));
    })
    .await?;
    let _alive = rig_node::declare_alive(&rig, &keys, "ros2-bridge").await?;
    // As the controller, it is up once the ROS 2 node is: its first twist came (the
    // run then starts, and no state is answered before the node is heard).
    let _as_controller = match args.as_controller {
        true => {
            tracing::info!(cmd_vel = %cmd_topic.as_str(), "waiting for the ROS 2 node's first twist");
            while !teleop.lock().expect("teleop lock").has_twist() {
                tokio::time::sleep(std::time::Duration::from_millis(10)).await;
            }
            Some(rig_node::declare_alive(&rig, &keys, "controller").await?)
        }
        false => None,
    };
    tracing::info!(
        state = %keys.state(),
        odom = %rmw::data_key(mapping, &odom_topic, &RosType::of::<msg::Odometry>()),
        cmd_vel = %rmw::data_key(mapping, &cmd_topic, &RosType::of::<Twist>()),
        teleop = teleop_on,
        "ros2-bridge ready"
    );
    shutdown_signal().await;
    let t = teleop.lock().expect("teleop lock").clone();
    tracing::info!(refused = t.refused, limited = t.limited, malformed = states.malformed(), "ros2-bridge stopped");
    drop((states, twist_subs, tokens));
    rig_node::close_session(rig).await?;
    rig_node::close_session(ros).await
}

//! A robot state as ROS 2 sees a robot: `nav_msgs/msg/Odometry` (frame `odom` →
//! `base_link`, the wheel speeds as the twist of `base_link`), the same transform in
//! `tf2_msgs/msg/TFMessage`, and the wheels as `sensor_msgs/msg/JointState`.
//! `base_link`'s origin is the rig's point P (docs/src/model.md), its x axis the heading.

use crate::msg::*;
use kinematics::Geometry;

/// The frame and joint names the adapter publishes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OdomFrames {
    pub odom: String,
    pub base_link: String,
    pub right_wheel_joint: String,
    pub left_wheel_joint: String,
}

impl Default for OdomFrames {
    fn default() -> Self {
        Self {
            odom: "odom".into(),
            base_link: "base_link".into(),
            right_wheel_joint: "right_wheel_joint".into(),
            left_wheel_joint: "left_wheel_joint".into(),
        }
    }
}

/// Turns robot states into odometry; keeps the wheels' angles, integrated from
/// their speeds over the states' stamps.
#[derive(Debug, Clone)]
pub struct Odom {
    geometry: Geometry,
    frames: OdomFrames,
    wheel_angle_rad: [f64; 2],
    last_stamp_ns: Option<u64>,
}

impl Odom {
    pub fn new(geometry: Geometry, frames: OdomFrames) -> Self {
        Self { geometry, frames, wheel_angle_rad: [0.0; 2], last_stamp_ns: None }
    }

    fn header(&self, stamp: Time) -> Header {
        Header { stamp, frame_id: self.frames.odom.clone() }
    }

    /// The twist of `base_link` (point P) in its own frame, from the wheel speeds:
    /// eq. (3) gives (v, ω), and eq. (4) (docs/src/model.md's corrected form) rotated into
    /// the body frame gives P's velocity (v, −d·ω).
    pub fn body_twist(&self, s: &proto::RobotState) -> Twist {
        let w = kinematics::WheelSpeeds { right_rad_s: s.wheels.right_rad_s, left_rad_s: s.wheels.left_rad_s };
        let t = self.geometry.twist_from_wheels(w);
        Twist {
            linear: Vector3 { x: t.v_m_s, y: -self.geometry.p_offset_m * t.omega_rad_s, z: 0.0 },
            angular: Vector3 { x: 0.0, y: 0.0, z: t.omega_rad_s },
        }
    }

    fn pose(s: &proto::RobotState) -> Pose {
        Pose {
            position: Vector3 { x: s.pose.x_m, y: s.pose.y_m, z: 0.0 },
            orientation: Quaternion::yaw(s.pose.theta_rad),
        }
    }

    /// `nav_msgs/msg/Odometry` of a state, stamped `stamp`. The covariances are zero:
    /// the rig states no uncertainty.
    pub fn odometry(&self, s: &proto::RobotState, stamp: Time) -> Odometry {
        Odometry {
            header: self.header(stamp),
            child_frame_id: self.frames.base_link.clone(),
            pose: PoseWithCovariance { pose: Self::pose(s), covariance: Covariance([0.0; 36]) },
            twist: TwistWithCovariance { twist: self.body_twist(s), covariance: Covariance([0.0; 36]) },
        }
    }

    /// The transform `odom` → `base_link` of a state.
    pub fn tf(&self, s: &proto::RobotState, stamp: Time) -> TfMessage {
        let p = Self::pose(s);
        TfMessage {
            transforms: vec![TransformStamped {
                header: self.header(stamp),
                child_frame_id: self.frames.base_link.clone(),
                transform: Transform { translation: p.position, rotation: p.orientation },
            }],
        }
    }

    /// The wheels' joint state: angle (integrated since the first state, rad) and
    /// speed (rad/s), right then left. A state older than the last one adds nothing.
    pub fn joint_state(&mut self, s: &proto::RobotState, stamp: Time) -> JointState {
        let now = s.header.stamp_ns;
        if let Some(last) = self.last_stamp_ns {
            if now > last {
                let dt_s = (now - last) as f64 * 1e-9;
                self.wheel_angle_rad[0] += s.wheels.right_rad_s * dt_s;
                self.wheel_angle_rad[1] += s.wheels.left_rad_s * dt_s;
            }
        }
        self.last_stamp_ns = Some(self.last_stamp_ns.map_or(now, |l| l.max(now)));
        JointState {
            header: Header { stamp, frame_id: self.frames.base_link.clone() },
            name: vec![self.frames.right_wheel_joint.clone(), self.frames.left_wheel_joint.clone()],
            position: self.wheel_angle_rad.to_vec(),
            velocity: vec![s.wheels.right_rad_s, s.wheels.left_rad_s],
            effort: vec![],
        }
    }
}

//! Sans-IO core of the rig's ROS 2 adapter (docs/src/ros2.md).
//!
//! - [`msg`]: the ROS 2 messages the adapter speaks, in CDR (XCDR1, little-endian,
//!   with its 4-byte encapsulation header), as rmw_zenoh carries them;
//! - [`rmw`]: rmw_zenoh's key expressions, liveliness tokens and per-sample
//!   attachment, and the types' names and RIHS01 hashes;
//! - [`Odom`]: a robot state as `nav_msgs/msg/Odometry`, `tf2_msgs/msg/TFMessage`
//!   and `sensor_msgs/msg/JointState` (time passed in);
//! - [`Teleop`]: a `geometry_msgs/msg/Twist` as a wheel command through model (2)
//!   inverted with the nominal geometry, with the wheel speed limit, refusing
//!   non-finite twists.
//!
//! No I/O and no clock: the node that moves the bytes lives elsewhere.

pub mod msg;
mod odom;
pub mod rmw;
mod teleop;

pub use odom::{Odom, OdomFrames};
pub use teleop::{Drive, Teleop, TeleopError, TeleopLoop};

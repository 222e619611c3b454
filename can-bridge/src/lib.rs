//! can-bridge: the rig's wheels on SocketCAN.
//!
//! Sans-IO library, in the order the bridge uses it:
//! [`config::BridgeConfig::load`] the bridge file; build one [`driver::MotorDriver`] per
//! wheel ([`driver::OdriveAxis`] for ODrive CANSimple); build a [`bridge::Bridge`] and
//! call [`bridge::Bridge::start`]; then feed it every CAN frame
//! ([`bridge::Bridge::handle_frame`]), every wheel command
//! ([`bridge::Bridge::handle_command`]), e-stops, and regular
//! [`bridge::Bridge::poll`]s; send the frames and publish the states and statuses it
//! returns. [`odrive`] holds the CANSimple codec, [`virtual_drive`] the emulated
//! ODrive axis of the `virtual-drive` binary, and [`lockstep_drive`] the same axes
//! stepping in lockstep (`virtual-drive --lockstep-period-s`).
//!
//! The binaries (`src/bin/`) own the sockets, Zenoh and the clock; [`socketcan_io`]
//! is their conversion to and from the `socketcan` crate's frames.

pub mod bridge;
pub mod config;
pub mod driver;
pub mod frame;
pub mod lockstep_drive;
pub mod odrive;
pub mod socketcan_io;
pub mod virtual_drive;

pub use frame::Frame;

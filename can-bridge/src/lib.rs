//! can-bridge: the rig's wheels on SocketCAN.
//!
//! Sans-IO library, in the order the bridge uses it: check the bridge file's text
//! with [`config::BridgeConfig::from_text`]; build the [`driver::MotorDriver`]s its
//! drive profile names with [`drives::drivers`] ([`driver::OdriveAxis`] per ODrive
//! axis, [`cia402_driver::Cia402Driver`] per CANopen node); build a [`bridge::Bridge`] and
//! call [`bridge::Bridge::start`]; then feed it every CAN frame
//! ([`bridge::Bridge::handle_frame`]), every wheel command
//! ([`bridge::Bridge::handle_command`]), e-stops, and regular
//! [`bridge::Bridge::poll`]s; send the frames and publish the states and statuses it
//! returns, and sleep until [`bridge::Bridge::poll_timeout`]; error frames and failed
//! writes go to [`bridge::Bridge::handle_bus_error`] and
//! [`bridge::Bridge::count_bus_error`] ([`bus`] follows the bus's state). [`odometry`] turns the
//! encoder estimates into the pose, [`odrive`] holds the CANSimple codec,
//! [`virtual_drive`] the emulated ODrive axis of the `virtual-drive` binary
//! ([`fault_schedule`] its scheduled faults), and [`lockstep_drive`] the same axes
//! stepping in lockstep (`virtual-drive --lockstep-period-s`). [`canopen`] holds the
//! CANopen (CiA 301) services and the CiA 402 drive profile, sans-IO.
//!
//! The library does no I/O and depends on no runtime, transport or socket crate: the
//! `can-bridge` and `virtual-drive` binaries (in `rig-node`) own the sockets, Zenoh
//! and the clock, and convert the codecs' [`Frame`] to and from SocketCAN frames.

pub mod bridge;
pub mod bus;
pub mod canopen;
pub mod cia402_driver;
pub mod config;
pub mod driver;
pub mod drives;
pub mod fault_schedule;
pub mod frame;
pub mod lockstep_drive;
pub mod odometry;
pub mod odrive;
pub mod virtual_drive;

pub use frame::Frame;

//! The trajectory-tracking controller of Ma, Shi and Zhang (2017), as corrected by
//! `docs/src/model.md`: switching functions (9), reaching law (11), control law
//! (13), adaptive law (14)/(18) with projection, and fuzzy-scheduled reaching gains
//! (Table 1); plus the Kanayama et al. (1990) baseline and the reference generator.
//!
//! This library is sans-IO: no sockets, no clock, no async runtime. Time comes in
//! with every state.
//!
//! Order of use: [`config::ControllerConfig::from_texts`] a scenario file for a
//! [`proto::ControllerKind`], build a [`control_loop::ControlLoop`] from it, and feed
//! it every [`proto::RobotState`]; publish the [`control_loop::Outputs`] it returns.
//! The pieces ([`law::AdaptiveSmc`], [`fuzzy::Mamdani`],
//! [`reference::ReferenceGenerator`]) are usable on their own.

pub mod config;
pub mod control_loop;
pub mod fuzzy;
pub mod law;
pub mod law_loop;
pub mod limits;
pub mod predictor;
pub mod reference;

pub use config::ControllerConfig;
pub use control_loop::{ControlLoop, Handled, Outputs, TimeBase};
pub use law::ControlLaw;
pub use law_loop::LawLoop;
pub use limits::{Limited, Limiter, WheelLimits};

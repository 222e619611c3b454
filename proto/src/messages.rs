use crate::{LoopDelay, Message};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Which clock a header's stamp is read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum ClockKind {
    /// Simulated time of a lockstep run: step k is stamped k·dt.
    Sim,
    /// The sender's monotonic clock (nanoseconds since it started).
    Monotonic,
}

/// Kind of process that sent a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum Role {
    Controller,
    PlantSim,
    CanBridge,
    Rig,
    Tool,
    /// A person driving the robot by hand (the ROS 2 adapter's `cmd_vel`), on the
    /// teleop key, which a plant heeds only when configured to.
    Teleop,
}

/// Who sent a message: its role and an instance number chosen at start-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct SenderId {
    pub role: Role,
    pub instance: u32,
}

/// Carried first in every message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Header {
    /// Per-sender, per-topic sequence number, starting at 0.
    pub seq: u64,
    pub stamp_ns: u64,
    pub clock: ClockKind,
    pub sender: SenderId,
}

/// Pose of point P in the world frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct Pose {
    pub x_m: f64,
    pub y_m: f64,
    pub theta_rad: f64,
}

/// Wheel angular speeds; right is ω1, left is ω2.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct WheelSpeeds {
    pub right_rad_s: f64,
    pub left_rad_s: f64,
}

impl WheelSpeeds {
    pub fn is_finite(&self) -> bool {
        self.right_rad_s.is_finite() && self.left_rad_s.is_finite()
    }
}

/// Wheel speed command from the controller. Key: [`crate::keys::Keys::wheel_cmd`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct WheelCommand {
    pub header: Header,
    /// `header.seq` of the [`RobotState`] this command was computed from.
    pub state_seq: u64,
    pub wheels: WheelSpeeds,
}

/// Measured state of the robot, from plant-sim or the CAN bridge (same key, same
/// message: the controller cannot tell them apart). Key: [`crate::keys::Keys::state`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RobotState {
    pub header: Header,
    pub pose: Pose,
    pub wheels: WheelSpeeds,
}

/// Reference robot sample the controller tracked for one state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Reference {
    pub header: Header,
    pub state_seq: u64,
    pub t_s: f64,
    pub pose: Pose,
    pub v_m_s: f64,
    pub omega_rad_s: f64,
    pub v_dot_m_s2: f64,
}

/// Which control law produced a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum ControllerKind {
    /// Adaptive sliding mode with fixed ("conventional") reaching-law gains.
    Conventional,
    /// Adaptive sliding mode with fuzzy-scheduled gains (Table 1).
    Fuzzy,
    /// Kanayama et al. (1990) baseline.
    Kanayama,
}

impl ControllerKind {
    /// Every kind, in the order the rig lists them.
    pub const ALL: [ControllerKind; 3] =
        [ControllerKind::Conventional, ControllerKind::Fuzzy, ControllerKind::Kanayama];

    /// The kind's name on command lines, in recordings and in summaries.
    pub const fn name(self) -> &'static str {
        match self {
            ControllerKind::Conventional => "conventional",
            ControllerKind::Fuzzy => "fuzzy",
            ControllerKind::Kanayama => "kanayama",
        }
    }

    /// The kind called `name` (see [`ControllerKind::name`]).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }
}

/// A name that is no [`ControllerKind`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown controller {name:?} (conventional, fuzzy or kanayama)")]
pub struct UnknownControllerKind {
    pub name: String,
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ControllerKind {
    type Err = UnknownControllerKind;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::from_name(s).ok_or_else(|| UnknownControllerKind { name: s.to_owned() })
    }
}

/// Bits of [`ControllerTelemetry::guards`]: which safety guard fired in a step.
pub mod guard {
    /// |g| of eq. (13) fell below g_min and was replaced by sign(g)·g_min.
    pub const DENOMINATOR_CLAMPED: u8 = 1 << 0;
    /// The projection f(β̂2) of eq. (18) was active (β̂2 ≤ λ).
    pub const PROJECTION_ACTIVE: u8 = 1 << 1;
    /// A fuzzy input was outside its universe and clamped into it.
    pub const FUZZY_INPUT_CLAMPED: u8 = 1 << 2;
    /// The computed command was not finite; zero wheel speeds were sent instead.
    pub const NON_FINITE_OUTPUT: u8 = 1 << 3;
    /// The state's time step was outside (0, max] and was clamped.
    pub const DT_CLAMPED: u8 = 1 << 4;
    /// The state itself was not finite; zero wheel speeds were sent.
    pub const NON_FINITE_INPUT: u8 = 1 << 5;
    /// The wheel limits (`[controller.limits]`) changed the command: it was clipped or
    /// scaled to the speed limit, or its change to the acceleration limit.
    pub const COMMAND_LIMITED: u8 = 1 << 6;
}

/// Everything the controller computed in one step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ControllerTelemetry {
    pub header: Header,
    pub state_seq: u64,
    pub kind: ControllerKind,
    pub t_s: f64,
    pub x_e_m: f64,
    pub y_e_m: f64,
    pub theta_e_rad: f64,
    pub s1: f64,
    pub s2: f64,
    pub k11: f64,
    pub k12: f64,
    pub k21: f64,
    pub k22: f64,
    /// Estimates used for this step's command (before this step's update).
    pub beta1_hat: f64,
    pub beta2_hat: f64,
    pub v_m_s: f64,
    pub omega_rad_s: f64,
    pub wheels: WheelSpeeds,
    /// Bit set of [`guard`] flags.
    pub guards: u8,
    /// The delay compensation's horizon for this step (0 without it).
    pub horizon_s: f64,
    /// The pose the law acted on: the measured one predicted over the horizon (the
    /// measured one itself without compensation).
    pub predicted_pose: Pose,
    /// The controller runs with wheel limits (`[controller.limits]`); without them the
    /// next two fields are 1 and `wheels`.
    pub limits_on: bool,
    /// How far the limits cut the command: the largest |wheel speed| sent over the
    /// largest computed (1 when the command was not limited, or was zero).
    pub limit_factor: f64,
    /// The wheel command the law computed, before the limits (`wheels` is what was sent).
    pub unlimited: WheelSpeeds,
}

/// Phase of a plant simulation run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum SimPhase {
    Running,
    Finished,
    /// Lockstep gave up waiting for a command.
    Failed,
    /// Ended before its last step on a Stop request or a signal (`rig stop`, Ctrl-C).
    Stopped,
}

/// Percentiles of the command round trip (state published → command received).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
pub struct LatencySummary {
    pub samples: u64,
    pub p50_ns: u64,
    pub p90_ns: u64,
    pub p99_ns: u64,
    pub max_ns: u64,
}

/// Progress and counters of plant-sim, published periodically and once at the end.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SimStatus {
    pub header: Header,
    pub phase: SimPhase,
    pub steps_done: u64,
    pub steps_total: u64,
    /// Real time: a command arrived after the step it answered had been integrated.
    pub late_commands: u64,
    /// Real time: a step was integrated with a held command because none had arrived.
    pub missing_commands: u64,
    /// Commands dropped because they were not finite.
    pub rejected_commands: u64,
    /// Payloads on the command key that did not decode.
    pub malformed_messages: u64,
    pub latency: LatencySummary,
}

/// What a run supervisor (the `rig` launcher) asks of plant-sim.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum RunCommand {
    /// Begin the run (plant-sim started with `--wait-for-start` waits for it).
    Start,
    /// End the run now.
    Stop,
}

/// Sent on [`crate::keys::Keys::sim_control`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct SimControl {
    pub header: Header,
    pub command: RunCommand,
}

/// State of one motor axis as the CAN bridge sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum AxisPhase {
    /// No heartbeat seen yet.
    Offline,
    /// Start-up sequence sent; waiting for closed loop.
    Starting,
    /// In closed-loop velocity control: may be driven.
    Ready,
    /// Stopped by the bridge (command timeout, e-stop, another axis's fault).
    Idle,
    /// Faulted: see [`AxisStatus::fault`].
    Fault,
}

/// Why an axis is faulted (or none).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum AxisFault {
    None,
    /// No heartbeat for three heartbeat periods.
    HeartbeatLost,
    /// The drive reported an error (its code is in `axis_error`).
    DriveError,
    /// The drive left closed-loop control by itself.
    LeftClosedLoop,
    /// The drive did not reach closed loop in time at start-up.
    StartupTimeout,
    /// The bridge's CAN controller went bus-off: no frame leaves it, every wheel was
    /// stopped (see [`BusStatus`]).
    BusOff,
}

/// One axis in a [`DriveStatus`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct AxisStatus {
    pub node_id: u8,
    pub phase: AxisPhase,
    pub fault: AxisFault,
    /// Last axis error the drive reported (0 = none).
    pub axis_error: u32,
    /// Last axis state the drive reported (ODrive numbering: 1 idle, 8 closed loop).
    pub drive_state: u8,
    /// Time since the last heartbeat, ns (u64::MAX if never).
    pub heartbeat_age_ns: u64,
    pub wheel_speed_rad_s: f64,
}

/// Status of the CAN bridge and its drives, published periodically.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DriveStatus {
    pub header: Header,
    pub right: AxisStatus,
    pub left: AxisStatus,
    /// Driving (fresh commands are being applied).
    pub driving: bool,
    pub estop_engaged: bool,
    pub commands_applied: u64,
    pub commands_stale: u64,
    pub commands_non_finite: u64,
    pub commands_foreign: u64,
    pub command_timeouts: u64,
    pub bus_errors: u64,
    pub malformed_frames: u64,
}

/// A CAN controller's error state (ISO 11898-1 fault confinement), from its error
/// frames: error active is normal; warning and passive mean a growing error count (a
/// loose connector, a missing terminator); bus-off sends nothing until restarted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum BusState {
    ErrorActive,
    ErrorWarning,
    ErrorPassive,
    BusOff,
}

/// The CAN bus as the bridge sees it (the kernel's error frames and the bridge's own
/// failed writes), published with each [`DriveStatus`]; counts since the bridge started,
/// over all of its interfaces.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BusStatus {
    pub header: Header,
    /// The worst state of the bridge's interfaces now.
    pub state: BusState,
    /// Error frames received.
    pub error_frames: u64,
    /// Entries into error warning, error passive and bus-off.
    pub error_warnings: u64,
    pub error_passive: u64,
    pub bus_off: u64,
    /// Controller restarts (after bus-off: the driver's restart-ms, or by hand).
    pub restarts: u64,
    /// Frames the bridge could not write (a full TX queue, ENOBUFS; an interface down),
    /// and transmissions the driver timed out.
    pub tx_failures: u64,
    pub tx_timeouts: u64,
    /// Frames lost to a controller's RX or TX buffer overflow.
    pub overflows: u64,
    /// The controller's TX and RX error counters, as last reported (0 if never).
    pub tx_error_counter: u8,
    pub rx_error_counter: u8,
}

impl BusStatus {
    /// A bus that is error active with nothing counted yet.
    pub fn clean(header: Header) -> Self {
        Self {
            header,
            state: BusState::ErrorActive,
            error_frames: 0,
            error_warnings: 0,
            error_passive: 0,
            bus_off: 0,
            restarts: 0,
            tx_failures: 0,
            tx_timeouts: 0,
            overflows: 0,
            tx_error_counter: 0,
            rx_error_counter: 0,
        }
    }
}

/// Emergency stop: `engaged` stops every wheel at once; releasing lets the bridge
/// start up again, and driving resumes on fresh commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct EStop {
    pub header: Header,
    pub engaged: bool,
}

macro_rules! impl_message {
    ($($t:ident),* $(,)?) => {$(
        impl Message for $t {
            const NAME: &'static str = stringify!($t);
            fn header(&self) -> &Header { &self.header }
            fn header_mut(&mut self) -> &mut Header { &mut self.header }
        }
    )*};
}

/// Calls the macro `$m` with every message type of the protocol, the one list of them
/// (the [`Message`] impls here, proto/tests/wire_doc.rs's generated layout).
#[macro_export]
macro_rules! for_each_message {
    ($m:ident) => {
        $m! {
            WheelCommand,
            RobotState,
            Reference,
            ControllerTelemetry,
            SimStatus,
            SimControl,
            DriveStatus,
            EStop,
            LoopDelay,
            BusStatus
        }
    };
}

for_each_message!(impl_message);

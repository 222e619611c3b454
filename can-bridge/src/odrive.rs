//! ODrive CANSimple codec: pure functions between [`Frame`]s and messages.
//!
//! 11-bit id = node_id << 5 | cmd_id; payloads little-endian. The messages the rig
//! uses, both directions (the bridge decodes what drives send, the emulated drives
//! decode what the bridge sends):
//!
//! | cmd | name | payload |
//! |---|---|---|
//! | 0x01 | Heartbeat | axis_error u32, axis_state u8, procedure_result u8, trajectory_done u8, reserved u8 |
//! | 0x02 | Estop | none |
//! | 0x07 | Set_Axis_State | requested_state u32 (1 idle, 8 closed loop) |
//! | 0x09 | Get_Encoder_Estimates | pos f32 (turns), vel f32 (turns/s); cyclic, or answered to an RTR |
//! | 0x0B | Set_Controller_Mode | control_mode u32 (2 velocity), input_mode u32 (1 passthrough, 2 velocity ramp) |
//! | 0x0D | Set_Input_Vel | vel f32 (turns/s), torque_ff f32 (N·m) |
//! | 0x18 | Clear_Errors | none (or identify u8) |

use crate::frame::Frame;

pub const CMD_HEARTBEAT: u8 = 0x01;
pub const CMD_ESTOP: u8 = 0x02;
pub const CMD_SET_AXIS_STATE: u8 = 0x07;
pub const CMD_ENCODER_ESTIMATES: u8 = 0x09;
pub const CMD_SET_CONTROLLER_MODE: u8 = 0x0B;
pub const CMD_SET_INPUT_VEL: u8 = 0x0D;
pub const CMD_CLEAR_ERRORS: u8 = 0x18;

/// ODrive axis states used here.
pub const AXIS_STATE_IDLE: u32 = 1;
pub const AXIS_STATE_CLOSED_LOOP: u32 = 8;
/// ODrive control and input modes used here.
pub const CONTROL_MODE_VELOCITY: u32 = 2;
pub const INPUT_MODE_PASSTHROUGH: u32 = 1;
pub const INPUT_MODE_VEL_RAMP: u32 = 2;
/// ODrive axis error bits the emulated drive raises.
pub const AXIS_ERROR_WATCHDOG_TIMER_EXPIRED: u32 = 0x0000_0800;
pub const AXIS_ERROR_ESTOP_REQUESTED: u32 = 0x0000_4000;

/// Every CANSimple message the rig sends or receives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message {
    Heartbeat {
        axis_error: u32,
        axis_state: u8,
        procedure_result: u8,
        trajectory_done: bool,
    },
    Estop,
    SetAxisState {
        requested_state: u32,
    },
    /// An RTR asking for [`Message::EncoderEstimates`].
    EncoderEstimatesRequest,
    EncoderEstimates {
        pos_turns: f32,
        vel_turns_s: f32,
    },
    SetControllerMode {
        control_mode: u32,
        input_mode: u32,
    },
    SetInputVel {
        vel_turns_s: f32,
        torque_ff_nm: f32,
    },
    ClearErrors,
}

/// Why a frame is not a CANSimple message of the rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("frame id {id:#05x}: command {cmd:#04x} is not one the rig speaks")]
    UnknownCommand { id: u16, cmd: u8 },
    #[error("frame id {id:#05x}: {len} bytes, command {cmd:#04x} needs {need}")]
    BadLength { id: u16, cmd: u8, len: u8, need: u8 },
    #[error("frame id {id:#05x}: unexpected remote request for command {cmd:#04x}")]
    UnexpectedRemote { id: u16, cmd: u8 },
    #[error("frame id {id:#05x}: length {len} is more than a classic CAN frame's 8 bytes")]
    TooLong { id: u16, len: u8 },
}

/// The arbitration id of a command to or from `node` (0..=63).
pub fn frame_id(node: u8, cmd: u8) -> u16 {
    (u16::from(node & 0x3F) << 5) | u16::from(cmd & 0x1F)
}

/// Splits an id into (node, cmd).
pub fn split_id(id: u16) -> (u8, u8) {
    (((id >> 5) & 0x3F) as u8, (id & 0x1F) as u8)
}

fn two_u32(a: u32, b: u32) -> [u8; 8] {
    let mut d = [0; 8];
    d[..4].copy_from_slice(&a.to_le_bytes());
    d[4..].copy_from_slice(&b.to_le_bytes());
    d
}

fn two_f32(a: f32, b: f32) -> [u8; 8] {
    two_u32(a.to_bits(), b.to_bits())
}

/// Encodes a message to or from `node`.
pub fn encode(node: u8, msg: &Message) -> Frame {
    let id = |cmd| frame_id(node, cmd);
    match *msg {
        Message::Heartbeat { axis_error, axis_state, procedure_result, trajectory_done } => {
            let e = axis_error.to_le_bytes();
            Frame::data(
                id(CMD_HEARTBEAT),
                &[e[0], e[1], e[2], e[3], axis_state, procedure_result, u8::from(trajectory_done), 0],
            )
        }
        Message::Estop => Frame::data(id(CMD_ESTOP), &[]),
        Message::SetAxisState { requested_state } => {
            Frame::data(id(CMD_SET_AXIS_STATE), &requested_state.to_le_bytes())
        }
        Message::EncoderEstimatesRequest => Frame::remote(id(CMD_ENCODER_ESTIMATES), 8),
        Message::EncoderEstimates { pos_turns, vel_turns_s } => {
            Frame::data(id(CMD_ENCODER_ESTIMATES), &two_f32(pos_turns, vel_turns_s))
        }
        Message::SetControllerMode { control_mode, input_mode } => {
            Frame::data(id(CMD_SET_CONTROLLER_MODE), &two_u32(control_mode, input_mode))
        }
        Message::SetInputVel { vel_turns_s, torque_ff_nm } => {
            Frame::data(id(CMD_SET_INPUT_VEL), &two_f32(vel_turns_s, torque_ff_nm))
        }
        Message::ClearErrors => Frame::data(id(CMD_CLEAR_ERRORS), &[]),
    }
}

fn u32_at(d: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([d[at], d[at + 1], d[at + 2], d[at + 3]])
}

/// Decodes a frame into (node, message). Never panics.
pub fn decode(frame: &Frame) -> Result<(u8, Message), DecodeError> {
    let (node, cmd) = split_id(frame.id);
    if frame.len > 8 {
        return Err(DecodeError::TooLong { id: frame.id, len: frame.len });
    }
    let d = frame.payload();
    let need = |n: u8| {
        if frame.len < n {
            Err(DecodeError::BadLength { id: frame.id, cmd, len: frame.len, need: n })
        } else {
            Ok(())
        }
    };
    if frame.rtr {
        return match cmd {
            CMD_ENCODER_ESTIMATES => Ok((node, Message::EncoderEstimatesRequest)),
            _ => Err(DecodeError::UnexpectedRemote { id: frame.id, cmd }),
        };
    }
    let msg = match cmd {
        CMD_HEARTBEAT => {
            need(7)?;
            Message::Heartbeat {
                axis_error: u32_at(d, 0),
                axis_state: d[4],
                procedure_result: d[5],
                trajectory_done: d[6] & 1 != 0,
            }
        }
        CMD_ESTOP => Message::Estop,
        CMD_SET_AXIS_STATE => {
            need(4)?;
            Message::SetAxisState { requested_state: u32_at(d, 0) }
        }
        CMD_ENCODER_ESTIMATES => {
            need(8)?;
            Message::EncoderEstimates {
                pos_turns: f32::from_bits(u32_at(d, 0)),
                vel_turns_s: f32::from_bits(u32_at(d, 4)),
            }
        }
        CMD_SET_CONTROLLER_MODE => {
            need(8)?;
            Message::SetControllerMode { control_mode: u32_at(d, 0), input_mode: u32_at(d, 4) }
        }
        CMD_SET_INPUT_VEL => {
            need(8)?;
            Message::SetInputVel {
                vel_turns_s: f32::from_bits(u32_at(d, 0)),
                torque_ff_nm: f32::from_bits(u32_at(d, 4)),
            }
        }
        CMD_CLEAR_ERRORS => Message::ClearErrors,
        _ => return Err(DecodeError::UnknownCommand { id: frame.id, cmd }),
    };
    Ok((node, msg))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Golden frames, written out from ODrive's CANSimple documentation.
    #[test]
    fn golden_frames() {
        let cases: [(u8, Message, u16, &[u8]); 7] = [
            // node 1, Set_Input_Vel 2.0 turns/s (0x40000000), torque 0: id 1<<5|0x0D = 0x02D.
            (1, Message::SetInputVel { vel_turns_s: 2.0, torque_ff_nm: 0.0 }, 0x02D, &[0, 0, 0, 0x40, 0, 0, 0, 0]),
            // node 0, Set_Axis_State closed loop (8): id 0x007.
            (0, Message::SetAxisState { requested_state: 8 }, 0x007, &[8, 0, 0, 0]),
            // node 3, Set_Controller_Mode velocity (2) / passthrough (1): id 3<<5|0x0B = 0x06B.
            (3, Message::SetControllerMode { control_mode: 2, input_mode: 1 }, 0x06B, &[2, 0, 0, 0, 1, 0, 0, 0]),
            // node 1, Heartbeat: error 0x800, state 8, result 0, done: id 0x021.
            (
                1,
                Message::Heartbeat { axis_error: 0x800, axis_state: 8, procedure_result: 0, trajectory_done: true },
                0x021,
                &[0, 8, 0, 0, 8, 0, 1, 0],
            ),
            // node 2, encoder estimates pos −1.5 (0xBFC00000), vel 0.25 (0x3E800000): id 0x049.
            (
                2,
                Message::EncoderEstimates { pos_turns: -1.5, vel_turns_s: 0.25 },
                0x049,
                &[0, 0, 0xC0, 0xBF, 0, 0, 0x80, 0x3E],
            ),
            (5, Message::Estop, 0x0A2, &[]),
            (0, Message::ClearErrors, 0x018, &[]),
        ];
        for (node, msg, id, bytes) in cases {
            let f = encode(node, &msg);
            assert_eq!((f.id, f.payload()), (id, bytes), "{msg:?}");
            assert_eq!(decode(&f), Ok((node, msg)));
        }
        let rtr = encode(1, &Message::EncoderEstimatesRequest);
        assert_eq!((rtr.id, rtr.rtr, rtr.len), (0x029, true, 8));
        assert_eq!(decode(&rtr), Ok((1, Message::EncoderEstimatesRequest)));
    }

    #[test]
    fn short_and_unknown_frames_are_errors() {
        assert_eq!(
            decode(&Frame::data(0x02D, &[1, 2, 3])),
            Err(DecodeError::BadLength { id: 0x02D, cmd: 0x0D, len: 3, need: 8 })
        );
        assert_eq!(decode(&Frame::data(0x03F, &[])), Err(DecodeError::UnknownCommand { id: 0x03F, cmd: 0x1F }));
        assert_eq!(decode(&Frame::remote(0x021, 8)), Err(DecodeError::UnexpectedRemote { id: 0x021, cmd: 1 }));
        // Found by the fuzzer (fuzz/): a length past 8 once sliced out of bounds.
        let long = Frame { id: 0x009, rtr: false, len: 255, data: [0; 8] };
        assert_eq!(decode(&long), Err(DecodeError::TooLong { id: 0x009, len: 255 }));
        assert_eq!(long.payload().len(), 8);
    }

    proptest! {
        #[test]
        fn decoding_any_frame_never_panics(
            id in 0u16..0x800,
            rtr in any::<bool>(),
            len in any::<u8>(),
            data in any::<[u8; 8]>(),
        ) {
            let _ = decode(&Frame { id, rtr, len, data });
        }

        #[test]
        fn velocity_commands_round_trip(node in 0u8..64, v in any::<f32>(), t in any::<f32>()) {
            let f = encode(node, &Message::SetInputVel { vel_turns_s: v, torque_ff_nm: t });
            let (n, m) = decode(&f).unwrap();
            prop_assert_eq!(n, node);
            let Message::SetInputVel { vel_turns_s, torque_ff_nm } = m else { panic!() };
            prop_assert_eq!((vel_turns_s.to_bits(), torque_ff_nm.to_bits()), (v.to_bits(), t.to_bits()));
        }
    }
}

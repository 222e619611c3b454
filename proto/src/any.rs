//! A message of any topic, decoded once by the key it came on: what the launcher's
//! recorder, the MCAP writer and replay hand around.

use crate::keys::Topic;
use crate::{
    decode, encode, BusStatus, ControllerTelemetry, DecodeError, DriveStatus, EStop, Header, LoopDelay, Message,
    Reference, RobotState, SimControl, SimStatus, WheelCommand,
};

macro_rules! any_message {
    ($($topic:ident => $ty:ident),* $(,)?; also $($also:ident => $also_ty:ident),* $(,)?) => {
        /// One message of the protocol, tagged with its [`Topic`].
        #[derive(Debug, Clone, PartialEq)]
        pub enum AnyMessage {
            $($topic($ty),)*
            $($also($also_ty),)*
        }

        impl AnyMessage {
            /// Decodes `bytes` as the message type of `topic`; never panics.
            pub fn decode(topic: Topic, bytes: &[u8]) -> Result<Self, DecodeError> {
                Ok(match topic {
                    $(Topic::$topic => Self::$topic(decode(bytes)?),)*
                    $(Topic::$also => Self::$also(decode(bytes)?),)*
                })
            }

            /// The topic this message travels on.
            pub fn topic(&self) -> Topic {
                match self {
                    $(Self::$topic(_) => Topic::$topic,)*
                    $(Self::$also(_) => Topic::$also,)*
                }
            }

            pub fn header(&self) -> &Header {
                match self {
                    $(Self::$topic(m) => m.header(),)*
                    $(Self::$also(m) => m.header(),)*
                }
            }

            pub fn header_mut(&mut self) -> &mut Header {
                match self {
                    $(Self::$topic(m) => m.header_mut(),)*
                    $(Self::$also(m) => m.header_mut(),)*
                }
            }

            /// The message type's name ([`Message::NAME`]).
            pub fn name(&self) -> &'static str {
                match self {
                    $(Self::$topic(_) => <$ty as Message>::NAME,)*
                    $(Self::$also(_) => <$also_ty as Message>::NAME,)*
                }
            }

            /// The payload bytes, as [`encode`] makes them.
            pub fn encode(&self) -> Vec<u8> {
                match self {
                    $(Self::$topic(m) => encode(m),)*
                    $(Self::$also(m) => encode(m),)*
                }
            }
        }

        impl Topic {
            /// The name ([`Message::NAME`]) of the message type this topic carries.
            pub const fn message_name(self) -> &'static str {
                match self {
                    $(Topic::$topic => <$ty as Message>::NAME,)*
                    $(Topic::$also => <$also_ty as Message>::NAME,)*
                }
            }
        }

        $(impl From<$ty> for AnyMessage {
            fn from(m: $ty) -> Self {
                Self::$topic(m)
            }
        })*

        #[cfg(test)]
        #[test]
        fn every_topic_has_its_message_type() {
            assert_eq!([$(Topic::$topic,)* $(Topic::$also,)*], Topic::ALL);
        }
    };
}

any_message!(
    State => RobotState,
    WheelCmd => WheelCommand,
    Reference => Reference,
    ControllerTelemetry => ControllerTelemetry,
    SimStatus => SimStatus,
    SimControl => SimControl,
    DriveStatus => DriveStatus,
    EStop => EStop,
    LoopDelay => LoopDelay,
    BusStatus => BusStatus,
    // Topics of a message type listed above (no `From` of the type: it is the first's).
    ; also TeleopCmd => WheelCommand,
    EStopRelease => EStop,
    OperatorHeartbeat => EStop,
);

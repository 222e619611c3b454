//! Every message type of the protocol decodes arbitrary bytes without panicking, and
//! what decodes encodes back to bytes that decode to the same message.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| fuzz_bodies::proto_messages(data));

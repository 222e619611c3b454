//! Every message type of the protocol decodes arbitrary bytes without panicking, and
//! what decodes encodes back to bytes that decode to the same message.
#![no_main]

use libfuzzer_sys::fuzz_target;
use proto::{AnyMessage, Topic};

fuzz_target!(|data: &[u8]| {
    for topic in Topic::ALL {
        if let Ok(m) = AnyMessage::decode(topic, data) {
            let again = AnyMessage::decode(topic, &m.encode()).expect("an encoded message decodes");
            // NaN fields compare unequal; compare the bytes instead.
            assert_eq!(again.encode(), m.encode(), "{topic}: re-encoding changed the message");
        }
    }
});

//! The CANopen decoders (heartbeat, NMT, EMCY, the SDO client mid-transfer, PDO
//! unpacking) and the emulated drive's SDO server take any sequence of frames without
//! panicking.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| fuzz_bodies::canopen_frames(data));

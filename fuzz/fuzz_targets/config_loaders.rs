//! The scenario (plant and controller sides), fuzzy-system, bridge-config and
//! delay-histogram loaders take any text without panicking: a bad text is an error.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| fuzz_bodies::config_loaders(data));

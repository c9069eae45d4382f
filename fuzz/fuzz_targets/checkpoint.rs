//! The checkpoint loader on arbitrary bytes: it must return Ok or an error,
//! never panic, abort or read out of bounds.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = zerotouch::model::check_checkpoint(data);
});

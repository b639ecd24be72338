//! The motion-script parser never panics, and what it accepts writes back to itself.
#![no_main]

use libfuzzer_sys::fuzz_target;
use waam_pipeline::program::script;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(program) = script::parse(text) {
            let again = script::parse(&script::write(&program)).expect("written scripts parse");
            assert_eq!(again, program);
        }
    }
});

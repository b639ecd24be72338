//! The INFORM parser never panics, and jobs it accepts convert or fail with an error.
#![no_main]

use libfuzzer_sys::fuzz_target;
use waam_pipeline::program::inform;
use waam_pipeline::program::model::{Group, GroupKind};

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(job) = inform::parse(text) {
            let robot = |tool| Group {
                name: "r".into(),
                kind: GroupKind::Robot,
                dof: 6,
                tool_number: Some(tool),
                pulses_per_deg: vec![1000.0; 6],
                velocity_limits_rad_per_s: vec![3.0; 6],
            };
            let station = Group {
                name: "s".into(),
                kind: GroupKind::Station,
                dof: 2,
                tool_number: None,
                pulses_per_deg: vec![1000.0; 2],
                velocity_limits_rad_per_s: vec![2.0; 2],
            };
            let _ = inform::to_program(&job, &[robot(12), station, robot(2)]);
        }
    }
});

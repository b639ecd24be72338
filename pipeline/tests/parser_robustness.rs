//! The parsers of outside input on mutated real input: never a panic, and errors name a line
//! (the fuzz targets in fuzz/ do the same at scale; this runs in every test run).
#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use waam_pipeline::program::model::{Group, GroupKind};
use waam_pipeline::program::{inform, script};

const SAMPLES: [&str; 5] = [
    include_str!("data/inform-samples/AAA.JBI"),
    include_str!("data/inform-samples/R1-MOVE.JBI"),
    include_str!("data/inform-samples/R1-R2-S1.JBI"),
    include_str!("data/inform-samples/R1-S1-SAMPLE.JBI"),
    include_str!("data/inform-samples/S1-MOV.JBI"),
];

fn groups() -> Vec<Group> {
    let robot = |tool| Group {
        name: format!("r{tool}"),
        kind: GroupKind::Robot,
        dof: 6,
        tool_number: Some(tool),
        pulses_per_deg: vec![1000.0; 6],
        velocity_limits_rad_per_s: vec![3.0; 6],
    };
    let station = Group {
        name: "s1".into(),
        kind: GroupKind::Station,
        dof: 2,
        tool_number: None,
        pulses_per_deg: vec![1000.0; 2],
        velocity_limits_rad_per_s: vec![2.0; 2],
    };
    vec![robot(0), station, robot(1)]
}

fn mutate(text: &str, ops: &[(usize, u8, u8)]) -> String {
    let mut bytes = text.as_bytes().to_vec();
    for &(pos, op, ch) in ops {
        if bytes.is_empty() {
            break;
        }
        let i = pos % bytes.len();
        let c = b" ,=+-.0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZ\n/#()'"[ch as usize % 47];
        match op % 3 {
            0 => bytes[i] = c,
            1 => {
                bytes.remove(i);
            }
            _ => bytes.insert(i, c),
        }
    }
    String::from_utf8_lossy(&bytes).into_owned()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn mutated_inform_jobs_never_panic(sample in 0usize..5, ops in prop::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..6)) {
        let text = mutate(SAMPLES[sample], &ops);
        match inform::parse(&text) {
            Ok(job) => { let _ = inform::to_program(&job, &groups()); }
            Err(e) => prop_assert!(e.to_string().contains("line"), "error without a line: {e}"),
        }
    }

    #[test]
    fn arbitrary_text_never_panics_either_parser(text in "\\PC{0,400}") {
        let _ = inform::parse(&text);
        let _ = script::parse(&text);
    }
}

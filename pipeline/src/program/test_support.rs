//! Test helpers shared by the dialects' unit tests.

use super::model::{Group, GroupMove, MoveKind, Speed, Target};

/// The reference cell's groups: r1 (MA2010, tool 12), s1 (D500B), r2 (MA1440, tool 2).
pub(crate) fn groups() -> Vec<Group> {
    crate::program::from_plan::cell_groups(&waam_schemas::config::CellConfig::reference(), true)
        .expect("the reference cell has a welder, a positioner and a monitor")
}

pub(crate) fn mv(group: usize, kind: MoveKind, target: Target, speed: Speed) -> GroupMove {
    GroupMove { group, kind, target, speed }
}

pub(crate) fn j(values: &[f64]) -> Target {
    Target::Joints(values.to_vec())
}

pub(crate) fn lin(mm_per_s: f64) -> Speed {
    Speed::Linear { mm_per_s }
}

pub(crate) fn pct(percent: f64) -> Speed {
    Speed::Joint { percent }
}

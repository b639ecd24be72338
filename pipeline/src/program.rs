//! The program stage: robot programs from planned motion.
//!
//! [`model`] holds the universal motion primitives (moveJ/moveL/moveC for synchronised
//! groups, arc on/set/off); [`from_plan`] builds them from `/plan/layer_motion`; [`script`] is
//! their text form; [`inform`], [`rapid`] and [`fanuc`] translate them into controller
//! dialects (Yaskawa INFORM `.JBI`, ABB RAPID modules, FANUC TP `.LS`).

pub mod fanuc;
pub mod from_plan;
pub mod inform;
pub mod model;
pub mod rapid;
pub mod script;
pub mod stage;
#[cfg(test)]
pub(crate) mod test_support;

//! Robot programs: the universal motion primitives ([`model`]) and the dialects generated
//! from them.

pub mod model;

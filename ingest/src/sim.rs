//! The virtual cell: devices as pure state machines on the simulation clock, speaking the
//! codecs of [`crate::protocol`].
//!
//! - [`controller`]: the DX200's INFORM interpreter moving the 14 axes;
//! - [`weld_source`]: the Fronius TPS/i (WeldCom registers, CMT current and voltage);
//! - [`deposition`]: the world model, beads laid by the arc;
//! - [`ir`]: the FLIR A320 rendered from the monitoring robot's camera pose;
//! - [`laser`]: the line profiler across the bead behind the torch;
//! - [`scanner`]: the post-print 3D scan of the wall's skins.

pub mod controller;
pub mod deposition;
pub mod ir;
pub mod ir_thread;
pub mod laser;
pub mod scanner;
pub mod weld_source;

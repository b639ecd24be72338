//! The virtual cell: devices as pure state machines on the simulation clock, speaking the
//! codecs of [`crate::protocol`].
//!
//! - [`controller`]: the DX200's INFORM interpreter moving the 14 axes;
//! - [`weld_source`]: the Fronius TPS/i (WeldCom registers, CMT current and voltage);
//! - [`weld`]: the controller's end of the weld interface, through the register map;
//! - [`deposition`]: the world model, beads laid by the arc;
//! - [`ir`]: the FLIR A320 rendered from the monitoring robot's camera pose.

pub mod controller;
pub mod deposition;
pub mod ir;
pub mod laser;
pub mod weld;
pub mod weld_source;

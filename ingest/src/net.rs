//! Loopback transports between the virtual cell and the drivers (the protocols' own
//! transports, bound to 127.0.0.1 by default). Each pairs the simulated device's end with the
//! driver's end over a real socket, with fault injection on the device side.

pub mod feedback;
pub mod ftp;
pub mod hses;
pub mod modbus;

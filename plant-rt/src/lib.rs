//! The minibus plant model and the fixed-step executive. No I/O: no sockets, files, tokio or
//! iceoryx2.
//!
//! One module per component, each citing the paper section or textbook equation it implements:
//! [`road_load`] (4.1), [`planetary`] and [`driveline`] (4.2), [`gearbox`], [`battery`] (4.3), [`hv_bus`] (main contactor and precharge),
//! [`motor`] (4.4), [`engine`] (4.5), [`driver`]; the assembled plants [`hybrid`] and
//! [`conventional`]; [`friction_brake`]; [`energy`] bookkeeping. [`alloc_probe`] is the counting allocator of the
//! zero-allocation tests, [`test_rng`] the generator of the tests that compare a kernel with its
//! reference.

pub mod alloc_probe;
pub mod battery;
pub mod conventional;
pub mod driveline;
pub mod driver;
pub mod energy;
pub mod engine;
pub mod executive;
pub mod friction_brake;
pub mod gearbox;
pub mod hv_bus;
pub mod hybrid;
pub mod lag;
pub mod motor;
pub mod params;
pub mod planetary;
pub mod road_load;
pub mod test_rng;
pub mod units;

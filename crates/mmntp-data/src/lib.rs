//! Highway recordings and the samples the MMnTP model is trained on.
//!
//! Every reader produces a [`Recording`] in the highD model; the sample pipeline turns
//! recordings into windows of the 18 input features, targets and manoeuvre vectors
//! (SPEC section 1). Nothing here depends on the tensor core.

pub mod error;
pub mod highd;
pub mod recording;
pub mod synthetic;

pub use error::DataError;
pub use highd::{find_highd_recordings, read_highd, write_highd};
pub use recording::{DrivingDirection, Neighbour, Recording, SourceFormat, Track, VehicleClass};
pub use synthetic::{simulate, write_synthetic, SimulationConfig};

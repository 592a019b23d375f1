//! Highway recordings and the samples the MMnTP model is trained on.
//!
//! Every reader produces a [`Recording`] in the highD model; the sample pipeline turns
//! recordings into windows of the 18 input features, targets and manoeuvre vectors
//! (SPEC section 1). Nothing here depends on the tensor core.

pub mod recording;

pub use recording::{DrivingDirection, Neighbour, Recording, SourceFormat, Track, VehicleClass};

mod cells;
pub mod commonroad;
pub mod error;
pub mod exid;
pub mod geometry;
pub mod neighbours;
pub mod ngsim;

pub use commonroad::{read_commonroad, CommonRoadReading, LaneletMove};
pub use error::DataError;
pub use exid::{
    read_exid, read_exid_files, ExidNeighbours, ExidOptions, ExidReading, ExidReference,
};
pub use neighbours::fill_neighbours;
pub use ngsim::{
    read_ngsim, read_ngsim_portal_csv, read_ngsim_text, NgsimOptions, NgsimPeriod, NgsimReading,
};

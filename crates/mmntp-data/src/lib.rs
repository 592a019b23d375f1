//! Highway recordings and the samples the MMnTP model is trained on.
//!
//! Every reader produces a [`Recording`] in the highD model; the sample pipeline turns
//! recordings into windows of the 18 input features, targets and manoeuvre vectors
//! (SPEC section 1). Nothing here depends on the tensor core.

pub mod dataset;
pub mod error;
pub mod features;
pub mod highd;
pub mod labels;
pub mod npz;
pub mod recording;
pub mod split;
pub mod synthetic;
pub mod windows;

pub use error::DataError;
pub use highd::{find_highd_recordings, read_highd, write_highd};
pub use recording::{DrivingDirection, Neighbour, Recording, SourceFormat, Track, VehicleClass};
pub use synthetic::{simulate, write_synthetic, SimulationConfig};

pub use dataset::{prepare, Dataset, DatasetMeta, PrepareConfig, SplitCounts, FORMAT_VERSION};
pub use features::{Carriageway, RecordingIndex, SvSlot, TrackSteps, FEATURES, FEATURE_NAMES};
pub use labels::{ManoeuvreVector, LK, LLC, RLC};
pub use npz::export_npz;
pub use split::{Split, SplitConfig, Statistics};
pub use windows::{WindowConfig, WindowSet};

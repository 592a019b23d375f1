//! Highway recordings and the samples the MMnTP model is trained on.
//!
//! Every reader produces a [`Recording`] in the highD model; the sample pipeline turns
//! recordings into windows of the 18 input features, targets and manoeuvre vectors
//! (SPEC section 1). Nothing here depends on the tensor core.

pub mod at_frame;
mod cells;
pub mod commonroad;
pub mod dataset;
pub mod error;
pub mod exid;
pub mod features;
pub mod geometry;
pub mod highd;
pub mod labels;
pub mod motion;
pub mod neighbours;
pub mod ngsim;
pub mod npz;
pub mod recording;
pub mod scene;
pub mod source;
pub mod split;
pub mod store;
pub mod stream;
pub mod synthetic;
pub mod windows;

pub use commonroad::{read_commonroad, CommonRoadReading, LaneletMove};
pub use dataset::{
    is_dataset_file, prepare, Dataset, DatasetFile, DatasetMeta, PrepareConfig, SplitCounts,
    FORMAT_VERSION,
};
pub use error::DataError;
pub use exid::{
    read_exid, read_exid_files, ExidNeighbours, ExidOptions, ExidReading, ExidReference,
};
pub use features::{Carriageway, RecordingIndex, SvSlot, TrackSteps, FEATURES, FEATURE_NAMES};
pub use highd::{find_highd_recordings, read_highd, write_highd};
pub use labels::{ManoeuvreVector, LK, LLC, RLC};
pub use motion::{check_motion, repair_motion, MotionRepairs};
pub use neighbours::fill_neighbours;
pub use ngsim::{
    read_ngsim, read_ngsim_portal_csv, read_ngsim_text, NgsimOptions, NgsimPeriod, NgsimReading,
};
pub use npz::export_npz;
pub use recording::{DrivingDirection, Neighbour, Recording, SourceFormat, Track, VehicleClass};
pub use source::{FileFrame, Format, ReadOptions, SourceRecording, Unit};
pub use split::{Split, SplitConfig, SplitMethod, SplitRecording, Statistics};
pub use stream::{prepare_into, DatasetBuilder, DatasetPlan, DatasetWriter};
pub use synthetic::{simulate, write_synthetic, SimulationConfig};
pub use windows::{WindowConfig, WindowSet};

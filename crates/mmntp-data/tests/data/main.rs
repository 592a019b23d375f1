//! The integration tests of `mmntp-data`, one binary (one link) with a module per file;
//! `cargo test -p mmntp-data --test data <file>::` runs one file's tests.

mod at_frame;
mod commonroad_fuzz;
mod commonroad_reader;
mod dataset_files;
mod exid_reader;
mod highd_errors;
mod highd_fixture;
mod highd_roundtrip;
mod ngsim_fuzz;
mod ngsim_reader;
mod pipeline_fixture;
mod pipeline_frame;
mod pipeline_split;
mod pipeline_windows;
mod scene_boxes;
mod scene_dataset;
mod streaming_prepare;
mod synthetic_episodes;
mod synthetic_highway;
mod synthetic_live;
mod synthetic_profiles;

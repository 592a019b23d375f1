pub mod glue;
pub mod predictions;
pub mod protocol;
pub mod run_dir;
pub mod scoring;
pub mod svg;

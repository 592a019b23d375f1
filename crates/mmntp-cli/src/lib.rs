pub mod glue;
pub mod predictions;
pub mod scoring;
pub mod svg;

pub mod glue;
pub mod predictions;
pub mod protocol;
pub mod scoring;
pub mod svg;

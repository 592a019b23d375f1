pub mod glue;
pub mod svg;

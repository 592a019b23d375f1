//! mmntp-nn

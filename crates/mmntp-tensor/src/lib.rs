//! mmntp-tensor

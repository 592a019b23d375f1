//! mmntp-metrics

//! Trace replay: per-packet delay and loss from a measured path. (Skeleton.)

/// A delay/loss time series.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trace {}

/// A trace file that cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("bad trace")]
pub struct TraceError {}

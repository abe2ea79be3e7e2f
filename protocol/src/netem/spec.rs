//! The netem-like impairment string. (Skeleton.)

use std::fmt;
use std::str::FromStr;

/// A whole impairment, as `tc qdisc ... netem` would take it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NetemSpec {
    text: String,
}

impl NetemSpec {
    /// No impairment at all.
    pub fn none() -> NetemSpec {
        NetemSpec::default()
    }

    /// Whether it changes nothing.
    pub fn is_none(&self) -> bool {
        self.text.trim().is_empty()
    }

    /// Parses `text` and reads the trace file it names, if any: what the
    /// binaries call for `--netem-up` and `--netem-down`.
    pub fn load(text: &str) -> Result<NetemSpec, ParseError> {
        text.parse()
    }
}

/// A bad impairment string, pointing at the bad token.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct ParseError {
    message: String,
}

impl FromStr for NetemSpec {
    type Err = ParseError;

    fn from_str(text: &str) -> Result<NetemSpec, ParseError> {
        Ok(NetemSpec { text: text.to_owned() })
    }
}

impl fmt::Display for NetemSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.text)
    }
}

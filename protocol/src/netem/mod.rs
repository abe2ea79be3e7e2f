//! netem in user space: the Linux netem qdisc's impairments (delay with
//! jitter and correlation, loss models, duplication, reordering, corruption,
//! rate limiting, slotted delivery) plus trace replay, as a pure model on
//! explicit time, so the same impairment runs under a virtual clock in the
//! experiment harness, beneath quinn in both binaries ([`socket`]) and in the
//! standalone relay (`netem-relay`).
//!
//! ```
//! use teleop_protocol::netem::{Netem, NetemSpec};
//! let spec: NetemSpec = "delay 80ms 20ms 25% distribution normal loss 2%".parse().unwrap();
//! let mut link: Netem<Vec<u8>> = Netem::new(&spec, 7);
//! link.enqueue(0.0, vec![1, 2, 3]);
//! while let Some(due) = link.next_due_s() {
//!     let _packet = link.dequeue(due);
//! }
//! ```

mod model;
pub mod socket;
mod spec;
mod trace;

pub use model::{Netem, Payload, Stats, Verdict};
pub use socket::{ImpairedSocket, ImpairmentHandle, ImpairmentStats, LinkImpairment};
pub use spec::{NetemError, NetemSpec, ParseError};
pub use trace::{Trace, TraceError};

//! A CAN bus as the glue sees it, and an in-process bus for tests and the
//! simulator.

use super::RawFrame;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};

/// Frames each [`InProcessPort`] queues before it overflows: about 0.25 s of
/// the whole map's traffic at its nominal rates, enough for a reader that
/// runs every servo period.
pub const RX_QUEUE_FRAMES: usize = 1024;

/// What a bus reports besides frames (socketcan error frames, mapped).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BusError {
    /// The controller left the bus after too many errors; it sends and
    /// receives nothing until restarted.
    #[error("CAN controller is bus-off: check termination, wiring and bit rate")]
    BusOff,
    /// Error counters passed 127: the controller still works but may not
    /// flag errors; the bus is in trouble.
    #[error(
        "CAN controller is error-passive: many frames failed, check termination, wiring and that every node uses 500 kbit/s"
    )]
    ErrorPassive,
    /// Error counters passed the warning level (96).
    #[error("CAN error counters passed the warning level: the bus is noisy, check wiring and termination")]
    ErrorWarning,
    /// No node acknowledged a frame: nobody else is listening.
    #[error("no node acknowledged a CAN frame: check that the modules are powered and connected")]
    NoAck,
    /// Received frames were dropped because they were not read in time.
    #[error("CAN receive queue overflowed: frames were dropped because they were not read fast enough")]
    RxOverflow,
    /// The transmit queue is full; the frame was not sent.
    #[error("CAN transmit queue is full: the bus is congested or disconnected; frame not sent")]
    TxFull,
    /// Anything else the interface reported.
    #[error("CAN error: {0}")]
    Other(String),
    /// The interface is gone (device removed, bus dropped).
    #[error("CAN interface is closed")]
    Closed,
}

/// What [`CanBus::try_recv`] returns: a frame or an error report.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusEvent {
    /// A data frame from another node.
    Frame(RawFrame),
    /// An error the controller or the interface reported.
    Error(BusError),
}

/// A CAN interface as the glue sees it: never blocks, so a control loop can
/// call it every period.
pub trait CanBus: Send {
    /// Queues `frame` for transmission; an error if it cannot be.
    fn send(&mut self, frame: &RawFrame) -> Result<(), BusError>;
    /// The next received frame or error, if any is pending.
    fn try_recv(&mut self) -> Option<BusEvent>;
    /// The interface, for logs and error messages (`can0`, `in-process port 'drive'`).
    fn describe(&self) -> String;
}

impl<B: CanBus + ?Sized> CanBus for Box<B> {
    fn send(&mut self, frame: &RawFrame) -> Result<(), BusError> {
        (**self).send(frame)
    }
    fn try_recv(&mut self) -> Option<BusEvent> {
        (**self).try_recv()
    }
    fn describe(&self) -> String {
        (**self).describe()
    }
}

/// An in-process bus: every attached port sees every frame the others send
/// (as on a real bus, not its own), with a bounded queue per port (overflow
/// → that port gets one [`BusError::RxOverflow`] and the frame is dropped),
/// and a way to inject errors and to cut the bus (silence).
///
/// Cloning gives another handle on the same bus.
#[derive(Debug, Clone)]
pub struct InProcessBus {
    shared: Arc<Mutex<Shared>>,
}

impl Default for InProcessBus {
    fn default() -> Self {
        InProcessBus::new()
    }
}

impl InProcessBus {
    /// A bus with no ports, [`RX_QUEUE_FRAMES`] per port.
    pub fn new() -> InProcessBus {
        InProcessBus::with_capacity(RX_QUEUE_FRAMES)
    }

    /// A bus whose ports queue at most `frames` frames each (at least 1).
    pub fn with_capacity(frames: usize) -> InProcessBus {
        InProcessBus {
            shared: Arc::new(Mutex::new(Shared {
                ports: Vec::new(),
                next_port: 0,
                capacity: frames.max(1),
                cut: false,
            })),
        }
    }

    /// A new port on this bus; it receives what every other port sends from
    /// now on.
    pub fn attach(&self, name: &str) -> InProcessPort {
        let mut shared = lock(&self.shared);
        let id = shared.next_port;
        shared.next_port += 1;
        shared.ports.push(Slot {
            id,
            queue: VecDeque::new(),
            frames: 0,
            overflowed: false,
        });
        InProcessPort {
            shared: Arc::clone(&self.shared),
            id,
            name: name.to_owned(),
        }
    }

    /// Delivers `error` to every port (as if every controller saw it), after
    /// the frames already queued. Errors are never dropped for lack of room.
    pub fn inject_error(&self, error: BusError) {
        let mut shared = lock(&self.shared);
        for slot in &mut shared.ports {
            slot.queue.push_back(BusEvent::Error(error.clone()));
        }
    }

    /// Cuts (`true`) or reconnects the bus: while cut, sends succeed but the
    /// frames reach nobody, like a severed cable seen from a node's side.
    pub fn set_cut(&self, cut: bool) {
        lock(&self.shared).cut = cut;
    }

    /// How many ports are attached.
    pub fn ports(&self) -> usize {
        lock(&self.shared).ports.len()
    }
}

/// One node's connection to an [`InProcessBus`]; detaches when dropped.
#[derive(Debug)]
pub struct InProcessPort {
    shared: Arc<Mutex<Shared>>,
    id: u64,
    name: String,
}

impl InProcessPort {
    /// The name given at [`InProcessBus::attach`].
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Events waiting in this port's queue.
    pub fn pending(&self) -> usize {
        let shared = lock(&self.shared);
        shared
            .ports
            .iter()
            .find(|s| s.id == self.id)
            .map_or(0, |s| s.queue.len())
    }
}

impl CanBus for InProcessPort {
    fn send(&mut self, frame: &RawFrame) -> Result<(), BusError> {
        let mut shared = lock(&self.shared);
        if shared.cut {
            return Ok(());
        }
        let capacity = shared.capacity;
        for slot in shared.ports.iter_mut().filter(|s| s.id != self.id) {
            if slot.frames < capacity {
                slot.frames += 1;
                slot.queue.push_back(BusEvent::Frame(*frame));
            } else if !slot.overflowed {
                slot.overflowed = true;
                slot.queue.push_back(BusEvent::Error(BusError::RxOverflow));
            }
        }
        Ok(())
    }

    fn try_recv(&mut self) -> Option<BusEvent> {
        let mut shared = lock(&self.shared);
        let slot = shared.ports.iter_mut().find(|s| s.id == self.id)?;
        let event = slot.queue.pop_front()?;
        match event {
            BusEvent::Frame(_) => slot.frames -= 1,
            // Read: the next overflow is a new one and is reported again.
            BusEvent::Error(BusError::RxOverflow) => slot.overflowed = false,
            BusEvent::Error(_) => {}
        }
        Some(event)
    }

    fn describe(&self) -> String {
        format!("in-process CAN port '{}'", self.name)
    }
}

impl Drop for InProcessPort {
    fn drop(&mut self) {
        lock(&self.shared).ports.retain(|s| s.id != self.id);
    }
}

#[derive(Debug)]
struct Shared {
    ports: Vec<Slot>,
    next_port: u64,
    capacity: usize,
    cut: bool,
}

#[derive(Debug)]
struct Slot {
    id: u64,
    queue: VecDeque<BusEvent>,
    /// Frames (not error reports) in `queue`: the bounded part.
    frames: usize,
    /// Frames were dropped and the RxOverflow that says so is not read yet.
    overflowed: bool,
}

/// The bus state stays consistent even if a holder panicked (every update
/// is a single push or pop), so a poisoned lock is used as is.
fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(id: u16, b: u8) -> RawFrame {
        RawFrame::new(id, &[b]).unwrap()
    }

    fn frames(port: &mut InProcessPort) -> Vec<BusEvent> {
        std::iter::from_fn(|| port.try_recv()).collect()
    }

    #[test]
    fn every_other_port_sees_a_frame_the_sender_does_not() {
        let bus = InProcessBus::new();
        let mut a = bus.attach("a");
        let mut b = bus.attach("b");
        let mut c = bus.attach("c");
        a.send(&frame(0x20, 1)).unwrap();
        b.send(&frame(0x21, 2)).unwrap();
        assert_eq!(frames(&mut a), [BusEvent::Frame(frame(0x21, 2))]);
        assert_eq!(frames(&mut b), [BusEvent::Frame(frame(0x20, 1))]);
        assert_eq!(
            frames(&mut c),
            [BusEvent::Frame(frame(0x20, 1)), BusEvent::Frame(frame(0x21, 2))]
        );
        assert_eq!(c.try_recv(), None);
    }

    #[test]
    fn a_port_attached_later_sees_only_later_frames_and_a_dropped_port_detaches() {
        let bus = InProcessBus::new();
        let mut a = bus.attach("a");
        a.send(&frame(0x20, 1)).unwrap();
        let mut late = bus.attach("late");
        assert_eq!(late.try_recv(), None);
        assert_eq!(bus.ports(), 2);
        drop(late);
        assert_eq!(bus.ports(), 1);
        a.send(&frame(0x20, 2)).unwrap();
        assert_eq!(a.try_recv(), None);
    }

    #[test]
    fn overflow_drops_frames_and_reports_once_per_episode() {
        let bus = InProcessBus::with_capacity(3);
        let mut tx = bus.attach("tx");
        let mut rx = bus.attach("rx");
        for i in 0..6 {
            tx.send(&frame(0x20, i)).unwrap();
        }
        assert_eq!(rx.pending(), 4, "three frames and one overflow report");
        let got = frames(&mut rx);
        assert_eq!(
            got,
            [
                BusEvent::Frame(frame(0x20, 0)),
                BusEvent::Frame(frame(0x20, 1)),
                BusEvent::Frame(frame(0x20, 2)),
                BusEvent::Error(BusError::RxOverflow),
            ]
        );
        // The reader caught up: the next overflow is reported again.
        for i in 0..4 {
            tx.send(&frame(0x20, i)).unwrap();
        }
        assert_eq!(frames(&mut rx).last(), Some(&BusEvent::Error(BusError::RxOverflow)));
        // The sender's own queue is untouched by its overflowing peer.
        assert_eq!(tx.try_recv(), None);
    }

    #[test]
    fn a_cut_bus_delivers_nothing_until_reconnected() {
        let bus = InProcessBus::new();
        let mut a = bus.attach("a");
        let mut b = bus.attach("b");
        bus.set_cut(true);
        assert_eq!(a.send(&frame(0x20, 1)), Ok(()));
        assert_eq!(b.try_recv(), None);
        bus.set_cut(false);
        a.send(&frame(0x20, 2)).unwrap();
        assert_eq!(b.try_recv(), Some(BusEvent::Frame(frame(0x20, 2))));
    }

    #[test]
    fn injected_errors_reach_every_port_in_order() {
        let bus = InProcessBus::new();
        let mut a = bus.attach("a");
        let mut b = bus.attach("b");
        a.send(&frame(0x20, 1)).unwrap();
        bus.inject_error(BusError::BusOff);
        assert_eq!(frames(&mut a), [BusEvent::Error(BusError::BusOff)]);
        assert_eq!(
            frames(&mut b),
            [BusEvent::Frame(frame(0x20, 1)), BusEvent::Error(BusError::BusOff)]
        );
    }

    #[test]
    fn clones_share_the_bus_and_ports_work_across_threads() {
        let bus = InProcessBus::new();
        let mut rx = bus.attach("rx");
        let other = bus.clone();
        std::thread::spawn(move || other.attach("tx").send(&frame(0x50, 7)).unwrap())
            .join()
            .unwrap();
        assert_eq!(rx.try_recv(), Some(BusEvent::Frame(frame(0x50, 7))));
        assert!(rx.describe().contains("'rx'"));
    }

    #[test]
    fn error_messages_say_what_to_check() {
        assert_eq!(
            BusError::BusOff.to_string(),
            "CAN controller is bus-off: check termination, wiring and bit rate"
        );
        assert!(BusError::NoAck.to_string().contains("powered"));
        assert_eq!(BusError::Other("x".into()).to_string(), "CAN error: x");
    }
}

//! [`SocketCanBus`]: a Linux SocketCAN interface as a [`CanBus`], on a
//! non-blocking raw `socketcan::CanSocket`. The only module here that
//! touches a CAN socket.
//!
//! It subscribes to every class of error frame and maps each cause to a
//! [`BusError`]: bus-off, controller problems (error-passive, warning, RX
//! and TX overflow), missing acknowledgements, and everything else the
//! controller reports (protocol and transceiver errors, restarts, TX
//! timeouts) as `Other` or `TxFull`. Two causes are not errors and are
//! counted, not reported: lost arbitration (normal CAN operation, the
//! controller retries) and "back to error-active" (a recovery). The error
//! counters that come with some frames are carried along in `Other`'s text
//! only when they are the whole frame.
//!
//! Frames outside the frame map's format (29-bit ids, remote frames) are
//! counted and skipped. CAN FD frames never reach a classic `CanSocket`
//! (the kernel delivers them only to sockets that ask with
//! `CAN_RAW_FD_FRAMES`).

use std::collections::VecDeque;
use std::io;

use socketcan::errors::ControllerProblems;
use socketcan::{CanError, CanFrame, CanSocket, EmbeddedFrame, ErrorCause, Frame, ShouldRetry};
use socketcan::{Socket, SocketOptions, StandardId};
use teleop_protocol::can::{BusError, BusEvent, CanBus, RawFrame};

/// The interface cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// Opening (or binding) the socket failed.
    #[error(
        "cannot open CAN interface `{interface}`: {source}. Check that it exists and is up: \
         `ip link set {interface} up type can bitrate 500000` for a real controller, or \
         `ip link add dev {interface} type vcan && ip link set {interface} up` for a virtual bus"
    )]
    Open {
        /// The interface.
        interface: String,
        /// What the kernel said.
        source: io::Error,
    },
    /// A socket option could not be set.
    #[error("cannot set up CAN interface `{interface}` ({what}): {source}")]
    Configure {
        /// The interface.
        interface: String,
        /// Which option.
        what: &'static str,
        /// What the kernel said.
        source: io::Error,
    },
}

/// A SocketCAN interface.
#[derive(Debug)]
pub struct SocketCanBus {
    socket: CanSocket,
    name: String,
    pending: VecDeque<BusError>,
    ignored_frames: u64,
    benign_errors: u64,
}

impl SocketCanBus {
    /// Opens `interface` (e.g. `can0`), non-blocking, with every error
    /// class subscribed.
    pub fn open(interface: &str) -> Result<SocketCanBus, OpenError> {
        let socket = CanSocket::open(interface).map_err(|source| OpenError::Open {
            interface: interface.to_owned(),
            source,
        })?;
        socket
            .set_error_filter_accept_all()
            .map_err(|source| OpenError::Configure {
                interface: interface.to_owned(),
                what: "error filter",
                source,
            })?;
        SocketCanBus::from_socket(socket, interface)
    }

    /// Wraps a socket opened elsewhere (its error filter as it is), made
    /// non-blocking. Tests give it one end of a Unix datagram pair.
    pub fn from_socket(socket: CanSocket, name: &str) -> Result<SocketCanBus, OpenError> {
        socket.set_nonblocking(true).map_err(|source| OpenError::Configure {
            interface: name.to_owned(),
            what: "non-blocking mode",
            source,
        })?;
        Ok(SocketCanBus {
            socket,
            name: name.to_owned(),
            pending: VecDeque::new(),
            ignored_frames: 0,
            benign_errors: 0,
        })
    }

    /// Frames skipped: 29-bit ids and remote frames.
    pub fn ignored_frames(&self) -> u64 {
        self.ignored_frames
    }

    /// Error frames that reported only lost arbitration or a recovery.
    pub fn benign_errors(&self) -> u64 {
        self.benign_errors
    }
}

impl CanBus for SocketCanBus {
    fn send(&mut self, frame: &RawFrame) -> Result<(), BusError> {
        let id = StandardId::new(frame.id()).ok_or(BusError::Other(format!("id 0x{:X} is not 11-bit", frame.id())))?;
        let out = CanFrame::new(id, frame.data()).ok_or(BusError::Other("more than 8 data bytes".into()))?;
        self.socket.write_frame(&out).map_err(|e| send_error(&e))
    }

    fn try_recv(&mut self) -> Option<BusEvent> {
        loop {
            if let Some(e) = self.pending.pop_front() {
                return Some(BusEvent::Error(e));
            }
            match self.socket.read_frame() {
                Ok(CanFrame::Data(f)) if !f.is_extended() => {
                    // An 11-bit id and at most 8 bytes: always a RawFrame.
                    match RawFrame::new(f.raw_id() as u16, f.data()) {
                        Ok(raw) => return Some(BusEvent::Frame(raw)),
                        Err(_) => self.ignored_frames += 1,
                    }
                }
                Ok(CanFrame::Data(_) | CanFrame::Remote(_)) => self.ignored_frames += 1,
                Ok(CanFrame::Error(f)) => {
                    let errors = bus_errors(&f.into_error());
                    if errors.is_empty() {
                        self.benign_errors += 1;
                    }
                    self.pending.extend(errors);
                }
                Err(e) if e.should_retry() => return None,
                Err(e) => return Some(BusEvent::Error(receive_error(&e))),
            }
        }
    }

    fn describe(&self) -> String {
        format!("SocketCAN `{}`", self.name)
    }
}

/// Every error an error frame reports, in the frame's order.
pub fn bus_errors(error: &CanError) -> Vec<BusError> {
    let mut out = Vec::new();
    for cause in error.causes() {
        match *cause {
            ErrorCause::LostArbitration(_) | ErrorCause::Counters { .. } => {}
            ErrorCause::BusOff => out.push(BusError::BusOff),
            ErrorCause::NoAck => out.push(BusError::NoAck),
            ErrorCause::TransmitTimeout => out.push(BusError::TxFull),
            ErrorCause::Controller(p) => {
                if p.intersects(ControllerProblems::RX_OVERFLOW) {
                    out.push(BusError::RxOverflow);
                }
                if p.intersects(ControllerProblems::TX_OVERFLOW) {
                    out.push(BusError::TxFull);
                }
                if p.intersects(ControllerProblems::RX_PASSIVE | ControllerProblems::TX_PASSIVE) {
                    out.push(BusError::ErrorPassive);
                }
                if p.intersects(ControllerProblems::RX_WARNING | ControllerProblems::TX_WARNING) {
                    out.push(BusError::ErrorWarning);
                }
                if p.is_empty() {
                    out.push(BusError::Other(cause.to_string()));
                }
            }
            _ => out.push(BusError::Other(cause.to_string())),
        }
    }
    out
}

fn send_error(e: &io::Error) -> BusError {
    match e.raw_os_error() {
        // The queue towards the controller is full: nothing leaves (no
        // other node acknowledges, or the bus is saturated).
        Some(libc::ENOBUFS) | Some(libc::EAGAIN) => BusError::TxFull,
        Some(libc::ENETDOWN) | Some(libc::ENODEV) | Some(libc::ENXIO) => BusError::Closed,
        _ => BusError::Other(format!("send: {e}")),
    }
}

fn receive_error(e: &io::Error) -> BusError {
    match e.raw_os_error() {
        Some(libc::ENETDOWN) | Some(libc::ENODEV) | Some(libc::ENXIO) | Some(libc::EBADF) => BusError::Closed,
        _ => BusError::Other(format!("receive: {e}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::fd::OwnedFd;
    use std::os::unix::net::UnixDatagram;

    /// A bus on one end of a datagram pair, and the other end to play the
    /// kernel: each datagram is one 16-byte `struct can_frame`.
    fn pair() -> (SocketCanBus, UnixDatagram) {
        let (ours, kernel) = UnixDatagram::pair().unwrap();
        let bus = SocketCanBus::from_socket(CanSocket::from(OwnedFd::from(ours)), "pair").unwrap();
        (bus, kernel)
    }

    /// `struct can_frame`: can_id (u32, host order), len, pad, res0,
    /// len8_dlc, data[8].
    fn image(can_id: u32, data: &[u8]) -> [u8; 16] {
        let mut b = [0u8; 16];
        b[..4].copy_from_slice(&can_id.to_ne_bytes());
        b[4] = data.len() as u8;
        b[8..8 + data.len()].copy_from_slice(data);
        b
    }

    #[test]
    fn the_frame_flags_are_the_kernels() {
        assert_eq!(libc::CAN_ERR_FLAG, 0x2000_0000);
        assert_eq!(libc::CAN_EFF_FLAG, 0x8000_0000);
        assert_eq!(libc::CAN_RTR_FLAG, 0x4000_0000);
        assert_eq!(libc::CAN_ERR_BUSOFF, 0x40);
        assert_eq!(libc::CAN_MTU, 16);
    }

    #[test]
    fn a_data_frame_is_read_byte_for_byte_and_nothing_pending_is_none() {
        let (mut bus, kernel) = pair();
        assert_eq!(bus.try_recv(), None);
        let payload = [0x10, 0x27, 0, 0, 0xF0, 0xD8, 0xFF, 0xFF];
        kernel.send(&image(0x020, &payload)).unwrap();
        assert_eq!(
            bus.try_recv(),
            Some(BusEvent::Frame(RawFrame::new(0x020, &payload).unwrap()))
        );
        assert_eq!(bus.try_recv(), None);
    }

    #[test]
    fn a_sent_frame_is_a_can_frame_image() {
        let (mut bus, kernel) = pair();
        bus.send(&RawFrame::new(0x011, &[0xE8, 0x03, 0x18, 0xFC, 7, 1]).unwrap())
            .unwrap();
        let mut b = [0u8; 32];
        let n = kernel.recv(&mut b).unwrap();
        assert_eq!(n, 16);
        let mut want = [0u8; 16];
        want[..4].copy_from_slice(&0x011u32.to_ne_bytes());
        want[4] = 6;
        want[8..14].copy_from_slice(&[0xE8, 0x03, 0x18, 0xFC, 7, 1]);
        assert_eq!(b[..16], want);
        // A zero-length DRIVE_STOP.
        bus.send(&RawFrame::new(0x010, &[]).unwrap()).unwrap();
        let n = kernel.recv(&mut b).unwrap();
        assert_eq!((n, &b[..5]), (16, &[0x10, 0, 0, 0, 0][..]));
    }

    #[test]
    fn error_frames_become_bus_errors() {
        let (mut bus, kernel) = pair();
        // Bus-off: CAN_ERR_FLAG | CAN_ERR_BUSOFF, eight zero data bytes.
        let mut busoff = [0u8; 16];
        busoff[..4].copy_from_slice(&0x2000_0040u32.to_ne_bytes());
        busoff[4] = 8;
        kernel.send(&busoff).unwrap();
        assert_eq!(bus.try_recv(), Some(BusEvent::Error(BusError::BusOff)));
        // Controller problems (CAN_ERR_CRTL) with RX passive and TX warning
        // in data[1], and no ack (CAN_ERR_ACK): three errors, in order.
        let mut data = [0u8; 8];
        data[1] = 0x10 | 0x08;
        kernel.send(&image(0x2000_0000 | 0x04 | 0x20, &data)).unwrap();
        assert_eq!(bus.try_recv(), Some(BusEvent::Error(BusError::ErrorPassive)));
        assert_eq!(bus.try_recv(), Some(BusEvent::Error(BusError::ErrorWarning)));
        assert_eq!(bus.try_recv(), Some(BusEvent::Error(BusError::NoAck)));
        // RX overflow.
        let mut data = [0u8; 8];
        data[1] = 0x01;
        kernel.send(&image(0x2000_0004, &data)).unwrap();
        assert_eq!(bus.try_recv(), Some(BusEvent::Error(BusError::RxOverflow)));
        // Lost arbitration and "back to error-active" are not errors: the
        // frame after them comes through.
        kernel.send(&image(0x2000_0002, &[0, 0, 0, 0, 0, 0, 0, 0])).unwrap();
        let mut data = [0u8; 8];
        data[1] = 0x40;
        kernel.send(&image(0x2000_0004, &data)).unwrap();
        kernel.send(&image(0x050, &[1])).unwrap();
        assert_eq!(
            bus.try_recv(),
            Some(BusEvent::Frame(RawFrame::new(0x050, &[1]).unwrap()))
        );
        assert_eq!(bus.benign_errors(), 2);
        // A protocol violation is an error too.
        kernel.send(&image(0x2000_0008, &[0, 0, 0x04, 0, 0, 0, 0, 0])).unwrap();
        assert!(matches!(bus.try_recv(), Some(BusEvent::Error(BusError::Other(_)))));
    }

    #[test]
    fn extended_and_remote_frames_are_counted_and_skipped() {
        let (mut bus, kernel) = pair();
        kernel.send(&image(0x8000_0020, &[0; 8])).unwrap();
        let mut remote = image(0x4000_0020, &[]);
        remote[4] = 8;
        kernel.send(&remote).unwrap();
        kernel.send(&image(0x700 + 2, &[5])).unwrap();
        assert_eq!(
            bus.try_recv(),
            Some(BusEvent::Frame(RawFrame::new(0x702, &[5]).unwrap()))
        );
        assert_eq!(bus.ignored_frames(), 2);
    }

    #[test]
    fn a_missing_interface_names_itself_and_the_fix() {
        let e = SocketCanBus::open("nosuchcan7").unwrap_err().to_string();
        assert!(e.contains("`nosuchcan7`"), "{e}");
        assert!(e.contains("ip link set nosuchcan7 up type can bitrate 500000"), "{e}");
    }
}

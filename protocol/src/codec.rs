//! One encode and one decode entry point for every message.
//!
//! postcard, no framing inside datagrams; on the control stream each message
//! is preceded by its length as a little-endian `u32` ([`frame`],
//! [`frame_len`]). Decoding refuses oversized input, trailing bytes and
//! anything postcard cannot read, with a typed error: input from the network
//! could be an attacker's.

use serde::Serialize;
use serde::de::DeserializeOwned;

/// A message could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Longer than the limit for its channel.
    #[error("message of {len} bytes is over the {max}-byte limit")]
    TooLarge {
        /// Its length.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// Not a message of this wire version.
    #[error("undecodable message: {0}")]
    Malformed(#[from] postcard::Error),
    /// A message followed by bytes that belong to none.
    #[error("message followed by {0} stray bytes")]
    TrailingBytes(usize),
}

/// A message could not be written.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// The encoded message is over the channel's limit.
    #[error("encoded message of {len} bytes is over the {max}-byte limit")]
    TooLarge {
        /// Its length.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// The serializer failed.
    #[error("cannot encode message: {0}")]
    Serialize(#[from] postcard::Error),
}

/// Encodes `message`, refusing results longer than `max` bytes.
pub fn encode<T: Serialize>(message: &T, max: usize) -> Result<Vec<u8>, EncodeError> {
    let bytes = postcard::to_stdvec(message)?;
    if bytes.len() > max {
        return Err(EncodeError::TooLarge { len: bytes.len(), max });
    }
    Ok(bytes)
}

/// Decodes one whole message of at most `max` bytes.
pub fn decode<T: DeserializeOwned>(bytes: &[u8], max: usize) -> Result<T, DecodeError> {
    if bytes.len() > max {
        return Err(DecodeError::TooLarge { len: bytes.len(), max });
    }
    let (message, rest) = postcard::take_from_bytes(bytes)?;
    if !rest.is_empty() {
        return Err(DecodeError::TrailingBytes(rest.len()));
    }
    Ok(message)
}

/// Encodes `message` for the control stream: length prefix, then body.
pub fn frame<T: Serialize>(message: &T, max: usize) -> Result<Vec<u8>, EncodeError> {
    let body = encode(message, max)?;
    let mut out = Vec::with_capacity(4 + body.len());
    // `encode` bounded the length by `max`, which callers keep far below u32::MAX.
    out.extend_from_slice(&(body.len() as u32).to_le_bytes());
    out.extend_from_slice(&body);
    Ok(out)
}

/// Reads a control-stream length prefix, refusing lengths over `max`
/// before anything is allocated.
pub fn frame_len(prefix: [u8; 4], max: usize) -> Result<usize, DecodeError> {
    let len = u32::from_le_bytes(prefix) as usize;
    if len > max {
        return Err(DecodeError::TooLarge { len, max });
    }
    Ok(len)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::operator_to_robot::{self as up, Command, Hello};
    use crate::robot_to_operator::{self as down, CommandEcho, Counters, Feedback, Status};
    use crate::{MAX_CONTROL_BYTES, MAX_DATAGRAM_BYTES, MAX_VIEW_BYTES, Role};
    use proptest::prelude::*;

    fn command() -> Command {
        Command {
            seq: 7,
            sent_at_us: 1_000,
            x_d: [0.05, 0.0],
            v_d: [1.0, -0.5],
            enable: true,
        }
    }

    fn feedback() -> Feedback {
        Feedback {
            seq: 3,
            robot_time_us: 2_000,
            echo: Some(CommandEcho {
                seq: 7,
                sent_at_us: 1_000,
                hold_us: 5,
            }),
            force: [-1.5, 0.25],
            pose: [1.0, 2.0, 0.5],
            twist: [0.25, -0.125],
            ranges: vec![10.7; 16],
            collision_vectors: vec![[-0.5, 0.0]; 8],
            status: Status(Status::CONTROLLED),
            counters: Counters::default(),
        }
    }

    fn view_frame() -> down::View {
        down::View::Frame(down::CameraFrame {
            seq: 4,
            taken_us: 3_000,
            width: 160,
            height: 96,
            fov_rad: 1.0,
            format: down::ImageFormat::Png,
            data: vec![0x89, b'P', b'N', b'G', 1, 2, 3],
        })
    }

    fn view_scene() -> down::View {
        down::View::Scene(down::Scene {
            t_us: 5_000,
            truth: [0.7, 0.7, 0.6],
            obstacles: vec![
                down::Outline::Circle {
                    centre: [2.0, 1.9],
                    radius: 0.3,
                },
                down::Outline::Polygon {
                    points: vec![[0.0, 0.0], [8.0, 0.0]],
                },
            ],
        })
    }

    fn hex(bytes: &[u8]) -> String {
        bytes.iter().map(|b| format!("{b:02x}")).collect()
    }

    /// A change to these bytes is a change to the wire: bump WIRE_VERSION.
    #[test]
    fn golden_command_bytes() {
        let bytes = encode(&up::Datagram::Command(command()), MAX_DATAGRAM_BYTES).unwrap();
        assert_eq!(
            hex(&bytes),
            "0007e8079a9999999999a93f0000000000000000000000000000f03f000000000000e0bf01"
        );
    }

    #[test]
    fn golden_hello_bytes() {
        let hello = up::Control::Hello(Hello {
            version: 1,
            role: Role::Observer,
            client_name: "op".into(),
        });
        assert_eq!(hex(&encode(&hello, MAX_CONTROL_BYTES).unwrap()), "000101026f70");
        assert_eq!(hex(&encode(&up::Control::EStop, MAX_CONTROL_BYTES).unwrap()), "02");
    }

    #[test]
    fn golden_feedback_prefix() {
        let bytes = encode(&down::Datagram::Feedback(feedback()), MAX_DATAGRAM_BYTES).unwrap();
        assert_eq!(hex(&bytes[..8]), "0003d00f0107e807");
        assert!(bytes.len() < 300, "feedback is {} bytes", bytes.len());
    }

    /// The status bits go on the wire as one varint before the counters: a
    /// new bit changes no existing message's bytes (an older operator shows
    /// the bits it knows), and the new bit's bytes are these.
    #[test]
    fn golden_base_fault_status_bytes() {
        let f = Feedback {
            status: Status(Status::BASE_FAULT),
            ..feedback()
        };
        let bytes = encode(&down::Datagram::Feedback(f), MAX_DATAGRAM_BYTES).unwrap();
        assert_eq!(hex(&bytes[bytes.len() - 9..]), "800200000000000000");
        let plain = encode(&down::Datagram::Feedback(feedback()), MAX_DATAGRAM_BYTES).unwrap();
        assert_eq!(hex(&plain[plain.len() - 8..]), "1000000000000000");
    }

    /// A change to these bytes is a change to the view stream: bump WIRE_VERSION.
    #[test]
    fn golden_view_bytes() {
        assert_eq!(
            hex(&encode(&view_frame(), MAX_VIEW_BYTES).unwrap()),
            "0004b817a001600000803f000789504e47010203"
        );
        let scene = encode(&view_scene(), MAX_VIEW_BYTES).unwrap();
        assert_eq!(
            hex(&scene),
            "018827666666666666e63f666666666666e63f333333333333e33f02\
             0000000040\
             3333f33f9a99993e\
             010200000000000000000000004100000000"
        );
        for view in [view_frame(), view_scene()] {
            let back: down::View = decode(&encode(&view, MAX_VIEW_BYTES).unwrap(), MAX_VIEW_BYTES).unwrap();
            assert_eq!(back, view);
            assert_eq!(back.validate(), Ok(()));
        }
    }

    #[test]
    fn round_trips() {
        let d = up::Datagram::Command(command());
        assert_eq!(decode::<up::Datagram>(&encode(&d, 64).unwrap(), 64).unwrap(), d);
        let f = down::Datagram::Feedback(feedback());
        let bytes = encode(&f, MAX_DATAGRAM_BYTES).unwrap();
        assert_eq!(decode::<down::Datagram>(&bytes, MAX_DATAGRAM_BYTES).unwrap(), f);
    }

    #[test]
    fn refuses_trailing_oversized_and_truncated() {
        let mut bytes = encode(&up::Datagram::Command(command()), 64).unwrap();
        bytes.push(0);
        assert_eq!(decode::<up::Datagram>(&bytes, 64), Err(DecodeError::TrailingBytes(1)));
        assert!(matches!(
            decode::<up::Datagram>(&[0; 65], 64),
            Err(DecodeError::TooLarge { len: 65, max: 64 })
        ));
        bytes.truncate(10);
        assert!(matches!(
            decode::<up::Datagram>(&bytes, 64),
            Err(DecodeError::Malformed(_))
        ));
        assert!(matches!(
            encode(&down::Datagram::Feedback(feedback()), 16),
            Err(EncodeError::TooLarge { .. })
        ));
    }

    #[test]
    fn frame_length_is_checked_before_reading() {
        let framed = frame(&up::Control::EStop, 16).unwrap();
        assert_eq!(framed, [1, 0, 0, 0, 2]);
        assert_eq!(frame_len([1, 0, 0, 0], 16), Ok(1));
        assert!(frame_len([0xff, 0xff, 0xff, 0x7f], 16).is_err());
    }

    proptest! {
        #[test]
        fn arbitrary_bytes_never_panic_any_decoder(bytes in proptest::collection::vec(any::<u8>(), 0..1200)) {
            let _ = decode::<up::Datagram>(&bytes, MAX_DATAGRAM_BYTES);
            let _ = decode::<up::Control>(&bytes, MAX_CONTROL_BYTES);
            let _ = decode::<down::Datagram>(&bytes, MAX_DATAGRAM_BYTES);
            let _ = decode::<down::Control>(&bytes, MAX_CONTROL_BYTES);
            if let Ok(view) = decode::<down::View>(&bytes, MAX_VIEW_BYTES) {
                let _ = view.validate();
            }
        }

        /// Bytes that start as a valid view message and are then corrupted
        /// reach deeper into the decoder than uniform noise.
        #[test]
        fn corrupted_view_messages_never_panic_the_decoder(
            flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
            cut in any::<prop::sample::Index>(),
            which in 0..2usize,
        ) {
            let mut bytes = encode(&[view_frame(), view_scene()][which], MAX_VIEW_BYTES).unwrap();
            for (at, value) in flips {
                let i = at.index(bytes.len());
                bytes[i] = value;
            }
            bytes.truncate(cut.index(bytes.len() + 1));
            if let Ok(view) = decode::<down::View>(&bytes, MAX_VIEW_BYTES) {
                let _ = view.validate();
            }
        }

        #[test]
        fn commands_round_trip(seq: u64, t: u64, x in any::<[f64; 2]>(), v in any::<[f64; 2]>(), enable: bool) {
            let c = up::Datagram::Command(Command { seq, sent_at_us: t, x_d: x, v_d: v, enable });
            let back: up::Datagram = decode(&encode(&c, MAX_DATAGRAM_BYTES).unwrap(), MAX_DATAGRAM_BYTES).unwrap();
            // Compare bits: NaN != NaN, and the codec must carry NaNs faithfully
            // for the robot to refuse them.
            let up::Datagram::Command(b) = back;
            prop_assert_eq!((b.seq, b.sent_at_us, b.enable), (seq, t, enable));
            prop_assert_eq!(b.x_d.map(f64::to_bits), x.map(f64::to_bits));
            prop_assert_eq!(b.v_d.map(f64::to_bits), v.map(f64::to_bits));
        }
    }
}

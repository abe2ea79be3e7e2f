//! The frame map's codec: golden bytes, round trips and rejections.

use super::*;
use proptest::prelude::*;

/// candump notation, `ID#HEX`, as in `deploy/can-frame-map.md`.
fn wire(m: CanMessage) -> String {
    m.encode().to_string()
}

fn raw(id: u16, data: &[u8]) -> RawFrame {
    RawFrame::new(id, data).unwrap()
}

/// A change to any of these strings is a change to the wire: firmware and
/// `deploy/can-frame-map.md` must change with it.
#[test]
fn golden_bytes_of_every_message() {
    let golden = [
        (CanMessage::DriveStop, "010#"),
        (
            CanMessage::DriveCommand {
                v_right_mps: 0.2,
                v_left_mps: -0.2,
                seq: 7,
                enable: true,
            },
            "011#C80038FF0701",
        ),
        (
            CanMessage::DriveCommand {
                v_right_mps: 0.0,
                v_left_mps: 1.5,
                seq: 255,
                enable: false,
            },
            "011#0000DC05FF00",
        ),
        (
            CanMessage::Encoders {
                right: 20_000,
                left: -1,
            },
            "020#204E0000FFFFFFFF",
        ),
        (
            CanMessage::DriveStatus {
                state: DriveState::WatchdogStopped,
                faults: fault::OVER_CURRENT | fault::OVER_TEMPERATURE,
                last_seq: 42,
            },
            "021#02052A00",
        ),
        (
            CanMessage::DriveStatus {
                state: DriveState::Running,
                faults: 0,
                last_seq: 7,
            },
            "021#01000700",
        ),
        (
            CanMessage::Gyro {
                yaw_rate_rps: 0.5,
                seq: 3,
            },
            "030#88130300",
        ),
        (
            CanMessage::Gyro {
                yaw_rate_rps: -1.0,
                seq: 4,
            },
            "030#F0D80400",
        ),
        (
            CanMessage::Compass {
                heading_rad: std::f64::consts::FRAC_PI_2,
                valid: true,
            },
            "031#5C3D01",
        ),
        (
            CanMessage::SonarBank {
                bank: 2,
                ranges_mm: [1000, 2500, NO_ECHO_MM, 0],
            },
            "042#E803C409FFFF0000",
        ),
        (
            CanMessage::SonarBank {
                bank: 0,
                ranges_mm: [300; 4],
            },
            "040#2C012C012C012C01",
        ),
        (CanMessage::SonarScanDone { seq: 0x1234 }, "044#3412"),
        (CanMessage::Bumpers { contacts: 0b1000_0001 }, "050#81"),
        (
            CanMessage::Heartbeat {
                node: node::MASTER,
                state: NmtState::BootUp,
            },
            "701#00",
        ),
        (
            CanMessage::Heartbeat {
                node: node::DRIVE,
                state: NmtState::Operational,
            },
            "702#05",
        ),
        (
            CanMessage::Heartbeat {
                node: node::BUMPER,
                state: NmtState::PreOperational,
            },
            "705#7F",
        ),
        (
            CanMessage::Heartbeat {
                node: node::IMU,
                state: NmtState::Stopped,
            },
            "704#04",
        ),
    ];
    for (message, bytes) in golden {
        assert_eq!(wire(message), bytes, "{message:?}");
        // And back: each golden frame decodes to its message (to the wire's
        // resolution).
        let back = CanMessage::decode(&message.encode()).unwrap();
        assert!(close(&message, &back), "{bytes} decodes to {back:?}");
    }
}

#[test]
fn ids_follow_the_map_and_priorities() {
    assert_eq!(CanMessage::DriveStop.id(), 0x010);
    assert_eq!(
        CanMessage::SonarBank {
            bank: 3,
            ranges_mm: [0; 4]
        }
        .id(),
        ids::SONAR_BANK_3
    );
    assert_eq!(ids::name(0x044), Some("SONAR_SCAN_DONE"));
    assert_eq!(ids::name(0x77F), Some("HEARTBEAT"));
    assert_eq!(ids::name(0x700), None);
}

#[test]
fn speeds_and_yaw_rates_saturate_on_encode_never_wrap() {
    let cmd = |v: f64| CanMessage::DriveCommand {
        v_right_mps: v,
        v_left_mps: -v,
        seq: 0,
        enable: true,
    };
    assert_eq!(wire(cmd(100.0)), "011#FF7F00800001");
    assert_eq!(wire(cmd(32.767)), "011#FF7F01800001");
    assert_eq!(wire(cmd(f64::INFINITY)), "011#FF7F00800001");
    assert_eq!(wire(cmd(f64::NAN)), "011#000000000001", "NaN is sent as a stop");
    let gyro = |w: f64| {
        wire(CanMessage::Gyro {
            yaw_rate_rps: w,
            seq: 0,
        })
    };
    assert_eq!(gyro(10.0), "030#FF7F0000");
    assert_eq!(gyro(-10.0), "030#00800000");
}

#[test]
fn headings_are_normalised_to_one_turn() {
    let units = |h: f64| {
        let CanMessage::Compass { heading_rad, .. } = CanMessage::decode(
            &CanMessage::Compass {
                heading_rad: h,
                valid: true,
            }
            .encode(),
        )
        .unwrap() else {
            unreachable!("a compass frame decodes to a compass message")
        };
        (heading_rad * HEADING_UNITS_PER_RAD).round() as u32
    };
    assert_eq!(units(-std::f64::consts::FRAC_PI_2), 47_124);
    assert_eq!(units(std::f64::consts::TAU - 1e-6), 0, "2π rounds to 0, not 62 832");
    assert_eq!(units(std::f64::consts::TAU - 1e-4), 62_831);
    assert_eq!(units(7.0), 7_168);
    assert_eq!(units(f64::NAN), 0);
}

#[test]
fn raw_frames_refuse_long_ids_and_data() {
    assert_eq!(RawFrame::new(0x800, &[]), Err(FrameError::IdOutOfRange { id: 0x800 }));
    assert_eq!(RawFrame::new(0x10, &[0; 9]), Err(FrameError::TooLong { len: 9 }));
    let f = raw(0x7FF, &[1, 2, 3]);
    assert_eq!((f.id(), f.dlc(), f.data()), (0x7FF, 3, &[1u8, 2, 3][..]));
}

#[test]
fn decode_refuses_unknown_ids() {
    for id in [0x000, 0x00F, 0x012, 0x022, 0x032, 0x045, 0x051, 0x700, 0x780, 0x7FF] {
        assert_eq!(
            CanMessage::decode(&raw(id, &[0])),
            Err(FrameError::UnknownId { id }),
            "0x{id:03X}"
        );
    }
}

#[test]
fn decode_names_expected_and_actual_dlc() {
    assert_eq!(
        CanMessage::decode(&raw(ids::DRIVE_CMD, &[0; 5])),
        Err(FrameError::WrongDlc {
            id: 0x011,
            name: "DRIVE_CMD",
            expected: 6,
            got: 5
        })
    );
    assert_eq!(
        CanMessage::decode(&raw(ids::DRIVE_STOP, &[0])),
        Err(FrameError::WrongDlc {
            id: 0x010,
            name: "DRIVE_STOP",
            expected: 0,
            got: 1
        })
    );
    let message = CanMessage::decode(&raw(ids::ENCODERS, &[0; 7]))
        .unwrap_err()
        .to_string();
    assert_eq!(message, "frame 0x020 (ENCODERS) has 7 data bytes, the frame map says 8");
}

#[test]
fn decode_refuses_reserved_bytes_bits_and_bad_enums() {
    let decode = |id, data: &[u8]| CanMessage::decode(&raw(id, data));
    assert_eq!(
        decode(ids::DRIVE_STATUS, &[1, 0, 7, 9]),
        Err(FrameError::ReservedByte {
            id: 0x021,
            name: "DRIVE_STATUS",
            index: 3,
            value: 9
        })
    );
    assert_eq!(
        decode(ids::GYRO, &[0, 0, 0, 1]),
        Err(FrameError::ReservedByte {
            id: 0x030,
            name: "GYRO",
            index: 3,
            value: 1
        })
    );
    assert_eq!(
        decode(ids::DRIVE_CMD, &[0, 0, 0, 0, 0, 0x03]),
        Err(FrameError::ReservedBits {
            id: 0x011,
            name: "DRIVE_CMD",
            field: "flags",
            bits: 0x02
        })
    );
    assert!(matches!(
        decode(ids::DRIVE_STATUS, &[1, 0x08, 0, 0]),
        Err(FrameError::ReservedBits { bits: 0x08, .. })
    ));
    assert!(matches!(
        decode(ids::DRIVE_STATUS, &[5, 0, 0, 0]),
        Err(FrameError::BadEnum { value: 5, .. })
    ));
    assert!(matches!(
        decode(0x702, &[0x01]),
        Err(FrameError::BadEnum {
            field: "NMT state",
            value: 1,
            ..
        })
    ));
    assert!(matches!(
        decode(ids::COMPASS, &[0, 0, 2]),
        Err(FrameError::BadEnum { value: 2, .. })
    ));
    assert_eq!(
        decode(
            ids::COMPASS,
            &62_832u16.to_le_bytes().iter().copied().chain([1]).collect::<Vec<_>>()
        ),
        Err(FrameError::OutOfRange {
            id: 0x031,
            name: "COMPASS",
            field: "heading",
            value: 62_832,
            max: 62_831
        })
    );
}

#[test]
fn try_encode_refuses_messages_without_a_frame() {
    let bank = CanMessage::SonarBank {
        bank: 4,
        ranges_mm: [0; 4],
    };
    assert_eq!(bank.try_encode(), Err(FrameError::BadBank { bank: 4 }));
    for node in [0, 128, 255] {
        let hb = CanMessage::Heartbeat {
            node,
            state: NmtState::Operational,
        };
        assert_eq!(hb.try_encode(), Err(FrameError::BadNode { node }));
    }
}

#[test]
#[should_panic(expected = "sonar bank 4 does not exist")]
fn encode_panics_on_a_bank_that_would_be_the_done_frame() {
    CanMessage::SonarBank {
        bank: 4,
        ranges_mm: [0; 4],
    }
    .encode();
}

/// The dlc the map gives each id.
fn map_dlc(id: u16) -> Option<u8> {
    Some(match id {
        ids::DRIVE_STOP => 0,
        ids::DRIVE_CMD => 6,
        ids::ENCODERS | ids::SONAR_BANK_0..=ids::SONAR_BANK_3 => 8,
        ids::DRIVE_STATUS | ids::GYRO => 4,
        ids::COMPASS => 3,
        ids::SONAR_SCAN_DONE => 2,
        ids::BUMPERS | 0x701..=0x77F => 1,
        _ => return None,
    })
}

fn any_message() -> impl Strategy<Value = CanMessage> {
    prop_oneof![
        Just(CanMessage::DriveStop),
        (-32.0f64..32.0, -32.0f64..32.0, any::<u8>(), any::<bool>()).prop_map(|(r, l, seq, enable)| {
            CanMessage::DriveCommand {
                v_right_mps: r,
                v_left_mps: l,
                seq,
                enable,
            }
        }),
        (any::<i32>(), any::<i32>()).prop_map(|(right, left)| CanMessage::Encoders { right, left }),
        (0u8..5, 0u8..8, any::<u8>()).prop_map(|(s, faults, last_seq)| CanMessage::DriveStatus {
            state: DriveState::from_code(s).unwrap(),
            faults,
            last_seq,
        }),
        (-3.2f64..3.2, any::<u8>()).prop_map(|(w, seq)| CanMessage::Gyro { yaw_rate_rps: w, seq }),
        (0.0..std::f64::consts::TAU - 1e-4, any::<bool>())
            .prop_map(|(h, valid)| CanMessage::Compass { heading_rad: h, valid }),
        (0u8..4, any::<[u16; 4]>()).prop_map(|(bank, ranges_mm)| CanMessage::SonarBank { bank, ranges_mm }),
        any::<u16>().prop_map(|seq| CanMessage::SonarScanDone { seq }),
        any::<u8>().prop_map(|contacts| CanMessage::Bumpers { contacts }),
        (1u8..=127, prop::sample::select(vec![0u8, 4, 5, 0x7F])).prop_map(|(node, s)| CanMessage::Heartbeat {
            node,
            state: NmtState::from_code(s).unwrap(),
        }),
    ]
}

/// Within the wire's resolution of each other (half a unit for scaled fields).
fn close(a: &CanMessage, b: &CanMessage) -> bool {
    let near = |x: f64, y: f64, units: f64| (x - y).abs() <= 0.5 / units + 1e-12;
    match (*a, *b) {
        (
            CanMessage::DriveCommand {
                v_right_mps: r1,
                v_left_mps: l1,
                seq: s1,
                enable: e1,
            },
            CanMessage::DriveCommand {
                v_right_mps: r2,
                v_left_mps: l2,
                seq: s2,
                enable: e2,
            },
        ) => near(r1, r2, SPEED_UNITS_PER_MPS) && near(l1, l2, SPEED_UNITS_PER_MPS) && s1 == s2 && e1 == e2,
        (
            CanMessage::Gyro {
                yaw_rate_rps: w1,
                seq: s1,
            },
            CanMessage::Gyro {
                yaw_rate_rps: w2,
                seq: s2,
            },
        ) => near(w1, w2, YAW_RATE_UNITS_PER_RPS) && s1 == s2,
        (
            CanMessage::Compass {
                heading_rad: h1,
                valid: v1,
            },
            CanMessage::Compass {
                heading_rad: h2,
                valid: v2,
            },
        ) => near(h1, h2, HEADING_UNITS_PER_RAD) && v1 == v2,
        _ => a == b,
    }
}

proptest! {
    #[test]
    fn messages_round_trip_within_resolution(m in any_message()) {
        let frame = m.encode();
        prop_assert_eq!(Some(frame.dlc()), map_dlc(frame.id()));
        let back = CanMessage::decode(&frame).unwrap();
        prop_assert!(close(&m, &back), "{:?} came back as {:?}", m, back);
        // Decoded values are on the grid: encoding them again is exact.
        prop_assert_eq!(back.encode(), frame);
    }

    /// The decoder is fed by devices: any frame gives a message or an error,
    /// and whatever decodes is the canonical encoding of its message.
    #[test]
    fn any_frame_decodes_canonically_or_errs(id in 0u16..=0x7FF, data in prop::collection::vec(any::<u8>(), 0..=8)) {
        let frame = raw(id, &data);
        match CanMessage::decode(&frame) {
            Ok(m) => prop_assert_eq!(m.encode(), frame),
            Err(FrameError::UnknownId { id: got }) => {
                prop_assert_eq!(got, id);
                prop_assert_eq!(map_dlc(id), None);
            }
            Err(FrameError::WrongDlc { expected, got, .. }) => {
                prop_assert_eq!(Some(expected), map_dlc(id));
                prop_assert_eq!(usize::from(got), data.len());
                prop_assert_ne!(expected, got);
            }
            Err(_) => prop_assert_eq!(Some(frame.dlc()), map_dlc(id)),
        }
    }

    /// Wrong dlc on a known id is always refused, naming both lengths.
    #[test]
    fn known_ids_refuse_every_other_dlc(pick in 0usize..12, len in 0usize..=8) {
        let known = [0x010, 0x011, 0x020, 0x021, 0x030, 0x031, 0x040, 0x041, 0x042, 0x043, 0x044, 0x050];
        let id = known[pick];
        let expected = map_dlc(id).unwrap();
        prop_assume!(usize::from(expected) != len);
        let got = CanMessage::decode(&raw(id, &vec![0; len]));
        prop_assert!(
            matches!(got, Err(FrameError::WrongDlc { expected: e, got: g, .. }) if e == expected && usize::from(g) == len),
            "{:?}", got
        );
    }

    /// Saturation keeps the sign and never exceeds the wire's range.
    #[test]
    fn speed_encoding_saturates_with_the_right_sign(v in any::<f64>()) {
        let m = CanMessage::DriveCommand { v_right_mps: v, v_left_mps: v, seq: 0, enable: true };
        let CanMessage::DriveCommand { v_right_mps: back, .. } = CanMessage::decode(&m.encode()).unwrap() else {
            unreachable!("a DRIVE_CMD frame decodes to a drive command")
        };
        prop_assert!(back.abs() <= 32.768);
        if v.is_nan() {
            prop_assert_eq!(back, 0.0);
        } else if v >= 32.767 {
            prop_assert_eq!(back, 32.767);
        } else if v <= -32.768 {
            prop_assert_eq!(back, -32.768);
        } else {
            prop_assert!((back - v).abs() <= 0.0005 + 1e-12);
        }
    }
}

//! The simulated CAN base against a test master on an in-process bus:
//! encoders, gyro, watchdog, stop latch, scans, bumpers, silence and the
//! frame map's rates. Time is explicit (whole milliseconds), noise seeded.

use sim_robot::can_base::{CanBaseConfig, SimCanBase};
use sim_robot::scenario::Scenario;
use sim_robot::sonar::SonarRing;
use teleop_protocol::can::{
    BusError, BusEvent, CanBus, CanMessage, DriveState, InProcessBus, InProcessPort, NO_ECHO_MM, NmtState, RawFrame,
    ids, node,
};

/// An open floor, optionally with `obstacles` (TOML `[[obstacle]]` tables),
/// and a noiseless ring so ranges are exact.
fn scenario(obstacles: &str) -> Scenario {
    let text = format!(
        r#"
name = "can-base-test"
duration_s = 60.0
[robot]
start = [0.0, 0.0]
[operator]
waypoints = [[1.0, 0.0]]
[sonar]
noise_sd_m = 0.0
noise_rel = 0.0
multipath_prob = 0.0
spurious_prob = 0.0
{obstacles}
"#
    );
    Scenario::parse(&text, "can_base.rs").unwrap()
}

fn quiet() -> CanBaseConfig {
    CanBaseConfig {
        gyro_noise_rps: 0.0,
        gyro_bias_rps: 0.0,
        compass_noise_rad: 0.0,
        ..CanBaseConfig::default()
    }
}

/// A base and a master port on one bus; every frame the master receives is
/// logged with the millisecond of the step that sent it.
struct Rig {
    bus: InProcessBus,
    master: InProcessPort,
    base: SimCanBase,
    log: Vec<(u32, CanMessage)>,
    errors: Vec<BusError>,
    seq: u8,
}

impl Rig {
    fn new(scenario: &Scenario, config: CanBaseConfig) -> Rig {
        let bus = InProcessBus::new();
        let master = bus.attach("master");
        let base = SimCanBase::new(scenario, 7, config, Box::new(bus.attach("base"))).unwrap();
        Rig {
            bus,
            master,
            base,
            log: Vec::new(),
            errors: Vec::new(),
            seq: 0,
        }
    }

    fn send(&mut self, message: CanMessage) {
        self.master.send(&message.encode()).unwrap();
    }

    fn drive(&mut self, v_right_mps: f64, v_left_mps: f64, enable: bool) {
        self.seq = self.seq.wrapping_add(1);
        self.send(CanMessage::DriveCommand {
            v_right_mps,
            v_left_mps,
            seq: self.seq,
            enable,
        });
    }

    fn step(&mut self, ms: u32) {
        self.base.step(f64::from(ms) / 1000.0);
        while let Some(event) = self.master.try_recv() {
            match event {
                BusEvent::Frame(f) => {
                    let m = CanMessage::decode(&f).unwrap_or_else(|e| panic!("the base sent {f}: {e}"));
                    self.log.push((ms, m));
                }
                BusEvent::Error(e) => self.errors.push(e),
            }
        }
    }

    fn since(&self, from_ms: u32) -> impl Iterator<Item = &(u32, CanMessage)> {
        self.log.iter().filter(move |(ms, _)| *ms >= from_ms)
    }

    fn last_encoders(&self) -> (i32, i32) {
        self.log
            .iter()
            .rev()
            .find_map(|(_, m)| match *m {
                CanMessage::Encoders { right, left } => Some((right, left)),
                _ => None,
            })
            .expect("encoder frames were sent")
    }

    fn statuses(&self) -> Vec<(u32, DriveState, u8)> {
        self.log
            .iter()
            .filter_map(|&(ms, m)| match m {
                CanMessage::DriveStatus { state, last_seq, .. } => Some((ms, state, last_seq)),
                _ => None,
            })
            .collect()
    }
}

#[test]
fn encoders_count_one_metre_as_twenty_thousand_ticks() {
    let mut rig = Rig::new(&scenario(""), quiet());
    for ms in (0..=5_000).step_by(10) {
        if ms < 5_000 {
            rig.drive(0.2, 0.2, true);
        } else {
            rig.send(CanMessage::DriveStop);
        }
        rig.step(ms);
    }
    for ms in (5_010..=5_100).step_by(10) {
        rig.step(ms);
    }
    let (right, left) = rig.last_encoders();
    assert!((right - 20_000).abs() <= 2, "right {right}");
    assert!((left - 20_000).abs() <= 2, "left {left}");
    let x = rig.base.truth().translation.x;
    assert!((x - 1.0).abs() < 1e-6, "travelled {x} m");
    assert_eq!(rig.base.drive_state(), DriveState::Stopped);
}

#[test]
fn encoders_count_backwards_and_per_wheel() {
    let mut rig = Rig::new(&scenario(""), quiet());
    // Spin on the spot for 0.5 s: right forward 0.1 m/s, left backward.
    for ms in (0..=500).step_by(10) {
        if ms < 500 {
            rig.drive(0.1, -0.1, true);
        } else {
            rig.send(CanMessage::DriveStop);
        }
        rig.step(ms);
    }
    rig.step(510);
    let (right, left) = rig.last_encoders();
    assert!(
        (right - 1_000).abs() <= 1 && (left + 1_000).abs() <= 1,
        "{right} {left}"
    );
}

#[test]
fn the_gyro_reports_the_turn_rate_and_the_compass_the_heading() {
    let mut rig = Rig::new(&scenario(""), CanBaseConfig::default());
    let omega = 0.2 / 0.35; // eq 7 with the default 0.35 m wheel base
    for ms in (0..=1_000).step_by(10) {
        rig.drive(0.1, -0.1, true);
        rig.step(ms);
    }
    let gyro: Vec<(u32, f64, u8)> = rig
        .since(100)
        .filter_map(|&(ms, m)| match m {
            CanMessage::Gyro { yaw_rate_rps, seq } => Some((ms, yaw_rate_rps, seq)),
            _ => None,
        })
        .collect();
    assert_eq!(gyro.len(), 91);
    let mean = gyro.iter().map(|g| g.1).sum::<f64>() / gyro.len() as f64;
    let bias = CanBaseConfig::default().gyro_bias_rps;
    // 91 samples of 0.002 rad/s noise: the mean is within 0.001 of ω + bias.
    assert!((mean - omega - bias).abs() < 0.001, "mean {mean}, ω {omega}");
    assert!(
        gyro.windows(2).all(|w| w[1].2 == w[0].2.wrapping_add(1)),
        "gyro seq counts up"
    );
    let heading = rig
        .log
        .iter()
        .rev()
        .find_map(|&(ms, m)| match m {
            CanMessage::Compass { heading_rad, valid } if ms == 1_000 => Some((heading_rad, valid)),
            _ => None,
        })
        .expect("a compass frame at 1 s");
    // Turning for 1 s at ω from heading 0; compass noise 0.02 rad.
    assert!(heading.1);
    assert!((heading.0 - omega).abs() < 0.08, "heading {}", heading.0);
}

#[test]
fn the_watchdog_stops_the_wheels_100_ms_after_the_last_command() {
    let mut rig = Rig::new(&scenario(""), quiet());
    for ms in 0..=1_500 {
        if ms <= 1_000 && ms % 10 == 0 {
            rig.drive(0.2, 0.2, true);
        }
        rig.step(ms);
        if ms == 1_099 {
            assert_eq!(rig.base.drive_state(), DriveState::Running);
        }
    }
    assert_eq!(rig.base.drive_state(), DriveState::WatchdogStopped);
    assert_eq!(rig.base.wheel_speeds(), (0.0, 0.0));
    assert_eq!(rig.base.counters().watchdog_stops, 1);
    // The change is reported in the step it happened, with the last seq.
    let change = rig
        .statuses()
        .into_iter()
        .find(|s| s.1 == DriveState::WatchdogStopped)
        .unwrap();
    assert_eq!(change, (1_100, DriveState::WatchdogStopped, rig.seq));
    // Moved for exactly 1.1 s, then stood still.
    let x = rig.base.truth().translation.x;
    assert!((x - 0.22).abs() < 1e-6, "travelled {x} m");
    let ticks_at_stop = rig
        .log
        .iter()
        .find_map(|&(ms, m)| match m {
            CanMessage::Encoders { right, .. } if ms == 1_100 => Some(right),
            _ => None,
        })
        .unwrap();
    assert_eq!(rig.last_encoders().0, ticks_at_stop);
}

#[test]
fn drive_stop_latches_until_an_enabled_command() {
    let mut rig = Rig::new(&scenario(""), quiet());
    for ms in (0..=200).step_by(10) {
        rig.drive(0.2, 0.2, true);
        rig.step(ms);
    }
    rig.send(CanMessage::DriveStop);
    rig.step(210);
    assert_eq!(rig.base.drive_state(), DriveState::Stopped);
    let stopped_at = rig.base.truth().translation.x;
    // Commands without enable keep it stopped, however fast they ask.
    for ms in (220..=500).step_by(10) {
        rig.drive(0.5, 0.5, false);
        rig.step(ms);
    }
    assert_eq!(rig.base.drive_state(), DriveState::Stopped);
    assert_eq!(rig.base.truth().translation.x, stopped_at);
    // The watchdog does not replace the latch: still Stopped after silence.
    for ms in (510..=800).step_by(10) {
        rig.step(ms);
    }
    assert_eq!(rig.base.drive_state(), DriveState::Stopped);
    rig.drive(0.2, 0.2, true);
    rig.step(810);
    rig.drive(0.2, 0.2, true);
    rig.step(820);
    assert_eq!(rig.base.drive_state(), DriveState::Running);
    assert!(rig.base.truth().translation.x > stopped_at + 0.0019);
    let states: Vec<DriveState> = rig.statuses().iter().map(|s| s.1).collect();
    let mut changes = states.clone();
    changes.dedup();
    assert_eq!(
        changes,
        [DriveState::Running, DriveState::Stopped, DriveState::Running],
        "{states:?}"
    );
}

#[test]
fn a_scan_is_four_banks_then_done_every_scan_period_with_the_wall_ranges() {
    let wall = "[[obstacle]]\nwall = { from = [2.0, -5.0], to = [2.0, 5.0] }";
    let scenario = scenario(wall);
    let mut rig = Rig::new(&scenario, quiet());
    for ms in (0..=200).step_by(10) {
        rig.step(ms);
    }
    let sonar: Vec<(u32, CanMessage)> = rig
        .log
        .iter()
        .filter(|(_, m)| matches!(m, CanMessage::SonarBank { .. } | CanMessage::SonarScanDone { .. }))
        .copied()
        .collect();
    assert_eq!(sonar.len(), 5 * 5, "five scans in 0..=200 ms at 50 ms");
    let ideal =
        SonarRing::new(scenario.sonar.clone(), 0)
            .unwrap()
            .scan_ideal(&scenario.world(), &scenario.start_pose(), 0.0);
    let expected: Vec<u16> = ideal
        .iter()
        .map(|&r| {
            if r >= scenario.sonar.max_range_m {
                NO_ECHO_MM
            } else {
                (r * 1000.0).round() as u16
            }
        })
        .collect();
    for (scan, frames) in sonar.chunks(5).enumerate() {
        let ms = frames[0].0;
        assert_eq!(ms, 50 * scan as u32);
        let mut ranges = Vec::new();
        for (k, (at, m)) in frames[..4].iter().enumerate() {
            let CanMessage::SonarBank { bank, ranges_mm } = *m else {
                panic!("scan {scan}: frame {k} is {m:?}, not a bank");
            };
            assert_eq!((*at, usize::from(bank)), (ms, k));
            ranges.extend(ranges_mm);
        }
        assert_eq!(frames[4], (ms, CanMessage::SonarScanDone { seq: scan as u16 }));
        assert_eq!(ranges, expected, "scan {scan}");
    }
    // The wall 2 m ahead, seen from the rim 0.2 m ahead of the centre.
    assert_eq!(expected[0], 1_800);
    assert_eq!(expected[8], NO_ECHO_MM, "nothing behind");
}

#[test]
fn bumpers_report_the_front_segment_on_contact_and_release() {
    let wall = "[[obstacle]]\nwall = { from = [0.35, -1.0], to = [0.35, 1.0] }";
    let mut rig = Rig::new(&scenario(wall), quiet());
    // Forward into the wall (the 0.2 m disc touches once the centre passes
    // x = 0.15, after 0.75 s), then back out (at 1.25 s).
    for ms in (0..=2_000).step_by(10) {
        let v = if ms < 1_000 { 0.2 } else { -0.2 };
        rig.drive(v, v, true);
        rig.step(ms);
    }
    let bumps: Vec<(u32, u8)> = rig
        .log
        .iter()
        .filter_map(|&(ms, m)| match m {
            CanMessage::Bumpers { contacts } => Some((ms, contacts)),
            _ => None,
        })
        .collect();
    let mut changes = bumps.clone();
    changes.dedup_by_key(|b| b.1);
    assert_eq!(
        changes.iter().map(|b| b.1).collect::<Vec<_>>(),
        [0, 0b1, 0],
        "{bumps:?}"
    );
    let (on, off) = (changes[1].0, changes[2].0);
    assert!(
        (750..=760).contains(&on) && (1_250..=1_260).contains(&off),
        "contact from {on} to {off} ms"
    );
    // Sent on change, not only at the 10 Hz ticks (which fall on whole 100 ms).
    assert_ne!(on % 100, 0);
    assert_eq!(rig.base.contacts(), 1);
}

#[test]
fn set_silent_stops_all_traffic_but_not_the_drive() {
    let mut rig = Rig::new(&scenario(""), quiet());
    for ms in (0..=600).step_by(10) {
        rig.base.set_silent((200..400).contains(&ms));
        rig.drive(0.1, 0.1, true);
        rig.step(ms);
    }
    assert_eq!(rig.since(200).filter(|(ms, _)| *ms < 400).count(), 0);
    assert!(rig.since(400).any(|(_, m)| matches!(m, CanMessage::Heartbeat { .. })));
    assert!(rig.since(400).any(|(_, m)| matches!(m, CanMessage::Encoders { .. })));
    // It still obeyed the commands sent while it was silent.
    assert_eq!(rig.base.counters().drive_commands, 61);
    assert_eq!(rig.base.drive_state(), DriveState::Running);
    assert!((rig.base.truth().translation.x - 0.06).abs() < 1e-6);
}

#[test]
fn rates_over_one_simulated_second_match_the_frame_map() {
    for step_ms in [1, 10] {
        let mut rig = Rig::new(&scenario(""), CanBaseConfig::default());
        for ms in (0..1_000).step_by(step_ms) {
            if ms % 10 == 0 {
                rig.drive(0.1, 0.1, true);
            }
            rig.step(ms);
        }
        let count = |id: u16| rig.log.iter().filter(|(_, m)| m.id() == id).count();
        assert_eq!(count(ids::ENCODERS), 100, "ENCODERS at {step_ms} ms steps");
        assert_eq!(count(ids::GYRO), 100, "GYRO at {step_ms} ms steps");
        assert_eq!(count(ids::COMPASS), 10);
        assert_eq!(count(ids::DRIVE_STATUS), 10, "no state change after the first command");
        assert_eq!(count(ids::BUMPERS), 10);
        assert_eq!(count(ids::SONAR_SCAN_DONE), 20, "T2 = 50 ms");
        for bank in ids::SONAR_BANK_0..=ids::SONAR_BANK_3 {
            assert_eq!(count(bank), 20);
        }
        for n in [node::DRIVE, node::SONAR, node::IMU, node::BUMPER] {
            let beats: Vec<NmtState> = rig
                .log
                .iter()
                .filter_map(|(_, m)| match *m {
                    CanMessage::Heartbeat { node, state } if node == n => Some(state),
                    _ => None,
                })
                .collect();
            assert_eq!(beats.len(), 10, "node {n}");
            assert_eq!(beats[0], NmtState::BootUp);
            assert!(beats[1..].iter().all(|s| *s == NmtState::Operational));
        }
        assert_eq!(rig.base.counters().frames_sent as usize, rig.log.len());
        assert!(rig.errors.is_empty(), "{:?}", rig.errors);
    }
}

#[test]
fn the_first_step_sends_one_frame_of_each_kind_and_boot_ups() {
    let mut rig = Rig::new(&scenario(""), quiet());
    rig.step(0);
    let ids: Vec<u16> = rig.log.iter().map(|(_, m)| m.id()).collect();
    assert_eq!(
        ids,
        [
            0x020, 0x021, 0x030, 0x031, 0x040, 0x041, 0x042, 0x043, 0x044, 0x050, 0x702, 0x703, 0x704, 0x705
        ]
    );
    assert_eq!(rig.log[0].1, CanMessage::Encoders { right: 0, left: 0 });
    assert_eq!(
        rig.log[1].1,
        CanMessage::DriveStatus {
            state: DriveState::Idle,
            faults: 0,
            last_seq: 0
        }
    );
}

#[test]
fn garbage_and_bus_errors_are_counted_not_obeyed() {
    let mut rig = Rig::new(&scenario(""), quiet());
    rig.step(0);
    rig.master
        .send(&RawFrame::new(0x011, &[0x10, 0x27, 0x10, 0x27, 1]).unwrap())
        .unwrap(); // dlc 5
    rig.master.send(&RawFrame::new(0x123, &[]).unwrap()).unwrap();
    rig.bus.inject_error(BusError::ErrorWarning);
    rig.step(10);
    let c = rig.base.counters();
    assert_eq!((c.decode_errors, c.bus_errors, c.drive_commands), (2, 1, 0));
    assert_eq!(rig.base.drive_state(), DriveState::Idle);
    assert_eq!(
        rig.errors,
        [BusError::ErrorWarning],
        "the master saw the injected error too"
    );
}

#[test]
fn faults_stop_the_wheels_and_are_reported() {
    let mut rig = Rig::new(&scenario(""), quiet());
    rig.drive(0.2, 0.2, true);
    rig.step(0);
    rig.base.set_drive_faults(0x02);
    rig.drive(0.2, 0.2, true);
    rig.step(10);
    assert_eq!(rig.base.drive_state(), DriveState::Fault);
    assert!(rig.log.iter().any(|&(ms, m)| ms == 10
        && m == CanMessage::DriveStatus {
            state: DriveState::Fault,
            faults: 0x02,
            last_seq: rig.seq
        }));
}

#[test]
fn the_same_seed_gives_the_same_frames() {
    let run = || {
        let mut rig = Rig::new(
            &scenario("[[obstacle]]\ncircle = { center = [1.5, 0.5], radius = 0.3 }"),
            CanBaseConfig::default(),
        );
        for ms in (0..=500).step_by(10) {
            rig.drive(0.3, 0.1, true);
            rig.step(ms);
        }
        rig.log
    };
    let (a, b) = (run(), run());
    assert_eq!(a, b);
    assert!(
        a.iter()
            .any(|(_, m)| matches!(m, CanMessage::Gyro { yaw_rate_rps, .. } if *yaw_rate_rps != 0.0))
    );
}

#[test]
fn a_ring_of_other_than_sixteen_is_refused() {
    let mut s = scenario("");
    s.sonar.count = 12;
    let bus = InProcessBus::new();
    let err = SimCanBase::new(&s, 0, CanBaseConfig::default(), Box::new(bus.attach("base")))
        .err()
        .expect("12 transducers do not fill four banks of four");
    assert_eq!(err.field, "count");
}

//! `robot-daemon can-monitor`: a bus watched through the frame map, for
//! bringing a base up. Every frame is named and decoded, refused frames say
//! why, and the summary compares each frame's rate with the rate the map
//! gives it, so "is the drive module sending its encoders at 100 Hz?" has an
//! answer before the daemon is asked to drive anything. Pure: fed events and
//! the time they were read.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use teleop_protocol::can::{
    BUMPERS_PERIOD_S, BusError, BusEvent, COMPASS_PERIOD_S, CanMessage, DRIVE_STATUS_PERIOD_S, ENCODERS_PERIOD_S,
    GYRO_PERIOD_S, HEARTBEAT_PERIOD_S, RawFrame, ids,
};

/// What one id did during the watch.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct IdStats {
    /// Frames that decoded.
    pub frames: u64,
    /// Frames that did not.
    pub refused: u64,
    /// When the first and the newest arrived (s).
    pub span_s: Option<(f64, f64)>,
}

impl IdStats {
    /// Frames per second between the first and the newest, once there are
    /// two.
    pub fn rate_hz(&self) -> Option<f64> {
        let (first, last) = self.span_s?;
        (self.frames > 1 && last > first).then(|| (self.frames - 1) as f64 / (last - first))
    }
}

/// The watch so far.
#[derive(Debug, Clone, Default)]
pub struct Monitor {
    ids: BTreeMap<u16, IdStats>,
    errors: BTreeMap<String, u64>,
}

impl Monitor {
    /// An empty watch.
    pub fn new() -> Monitor {
        Monitor::default()
    }

    /// Takes one event read at `now_s` and returns its line.
    pub fn event(&mut self, now_s: f64, event: &BusEvent) -> String {
        match event {
            BusEvent::Frame(frame) => self.frame(now_s, frame),
            BusEvent::Error(error) => self.error(now_s, error),
        }
    }

    fn frame(&mut self, now_s: f64, frame: &RawFrame) -> String {
        let stats = self.ids.entry(frame.id()).or_default();
        let decoded = CanMessage::decode(frame);
        match decoded {
            Ok(_) => {
                stats.frames += 1;
                stats.span_s = Some(stats.span_s.map_or((now_s, now_s), |(first, _)| (first, now_s)));
            }
            Err(_) => stats.refused += 1,
        }
        let name = ids::name(frame.id()).unwrap_or("?");
        // candump's `id#data`, padded (the frame's Display ignores widths).
        let raw = frame.to_string();
        match decoded {
            Ok(message) => format!("{now_s:9.3} s  {raw:<20} {name:<16} {message:?}"),
            Err(e) => format!("{now_s:9.3} s  {raw:<20} {name:<16} REFUSED: {e}"),
        }
    }

    fn error(&mut self, now_s: f64, error: &BusError) -> String {
        *self.errors.entry(error.to_string()).or_default() += 1;
        format!("{now_s:9.3} s  BUS ERROR: {error}")
    }

    /// Each id seen, with its statistics.
    pub fn ids(&self) -> &BTreeMap<u16, IdStats> {
        &self.ids
    }

    /// The summary: per id, the frames, the rate and the map's rate; then
    /// the bus errors; then the frame map's periodic frames never seen.
    pub fn summary(&self, watched_s: f64) -> String {
        let mut out =
            format!("{watched_s:.1} s watched\n  id     name              frames  refused   rate Hz   map Hz\n");
        for (id, s) in &self.ids {
            let rate = s.rate_hz().map_or_else(|| "-".to_owned(), |r| format!("{r:.1}"));
            let expected = expected_hz(*id).map_or_else(|| "-".to_owned(), |r| format!("{r:.0}"));
            let _ = writeln!(
                out,
                "  0x{id:03X}  {:<16} {:>7}  {:>7}  {rate:>8}  {expected:>7}",
                ids::name(*id).unwrap_or("(not in the map)"),
                s.frames,
                s.refused
            );
        }
        if self.errors.is_empty() {
            out.push_str("No bus errors.\n");
        }
        for (error, n) in &self.errors {
            let _ = writeln!(out, "Bus error ×{n}: {error}");
        }
        let missing: Vec<String> = PERIODIC
            .iter()
            .filter(|(id, _)| self.ids.get(id).is_none_or(|s| s.frames == 0))
            .map(|(id, _)| format!("0x{id:03X} {}", ids::name(*id).unwrap_or("?")))
            .collect();
        if !missing.is_empty() {
            let _ = writeln!(
                out,
                "Never heard (the map says they are periodic): {}",
                missing.join(", ")
            );
        }
        out
    }
}

/// The frame map's periodic frames and their periods (s). Sonar frames
/// follow the scan period, which the map leaves to the configuration.
const PERIODIC: [(u16, f64); 8] = [
    (ids::ENCODERS, ENCODERS_PERIOD_S),
    (ids::DRIVE_STATUS, DRIVE_STATUS_PERIOD_S),
    (ids::GYRO, GYRO_PERIOD_S),
    (ids::COMPASS, COMPASS_PERIOD_S),
    (ids::BUMPERS, BUMPERS_PERIOD_S),
    (ids::HEARTBEAT_BASE + 2, HEARTBEAT_PERIOD_S),
    (ids::HEARTBEAT_BASE + 3, HEARTBEAT_PERIOD_S),
    (ids::HEARTBEAT_BASE + 4, HEARTBEAT_PERIOD_S),
];

/// The rate the frame map gives `id`, if it is periodic.
pub fn expected_hz(id: u16) -> Option<f64> {
    if (ids::HEARTBEAT_BASE + 1..=ids::HEARTBEAT_BASE + 0x7F).contains(&id) {
        return Some(1.0 / HEARTBEAT_PERIOD_S);
    }
    PERIODIC.iter().find(|(i, _)| *i == id).map(|(_, period)| 1.0 / period)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_are_named_decoded_or_refused_with_the_reason() {
        let mut m = Monitor::new();
        let encoders = CanMessage::Encoders { right: 1234, left: -5 }.encode();
        let line = m.event(0.5, &BusEvent::Frame(encoders));
        assert!(line.contains("ENCODERS") && line.contains("right: 1234"), "{line}");
        let short = RawFrame::new(ids::ENCODERS, &[1, 2, 3]).unwrap();
        let line = m.event(0.6, &BusEvent::Frame(short));
        assert!(line.contains("REFUSED") && line.contains("3 data bytes"), "{line}");
        let line = m.event(0.7, &BusEvent::Error(BusError::BusOff));
        assert!(line.contains("bus-off"), "{line}");
        let s = m.ids()[&ids::ENCODERS];
        assert_eq!((s.frames, s.refused), (1, 1));
        let summary = m.summary(1.0);
        assert!(
            summary.contains("Bus error ×1") && summary.contains("bus-off"),
            "{summary}"
        );
        assert!(summary.contains("Never heard") && summary.contains("GYRO"), "{summary}");
    }

    #[test]
    fn the_rate_is_frames_over_their_span_and_the_map_gives_its_own() {
        let mut m = Monitor::new();
        for k in 0..11 {
            m.event(
                1.0 + 0.01 * f64::from(k),
                &BusEvent::Frame(
                    CanMessage::Gyro {
                        yaw_rate_rps: 0.0,
                        seq: 0,
                    }
                    .encode(),
                ),
            );
        }
        let rate = m.ids()[&ids::GYRO].rate_hz().unwrap();
        assert!((rate - 100.0).abs() < 1e-6, "{rate}");
        assert_eq!(expected_hz(ids::GYRO), Some(100.0));
        assert_eq!(expected_hz(ids::HEARTBEAT_BASE + 9), Some(10.0));
        assert_eq!(expected_hz(ids::DRIVE_CMD), None);
        assert_eq!(IdStats::default().rate_hz(), None);
    }
}

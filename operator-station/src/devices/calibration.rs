//! Raw device counts to stick units: centre, dead zone, range, inversion and
//! an expo curve. Pure, shared by every device (evdev axes, the serial
//! joystick's 10-bit ADCs).

use serde::{Deserialize, Serialize};

/// How one axis's raw counts become −1…1.
///
/// Counts between `min` and `centre` map to −1…0 and between `centre` and
/// `max` to 0…1, each half on its own scale, so a stick whose rest point is
/// off the middle of its range still reaches ±1 at both ends.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisCalibration {
    /// The count at one end of travel (reads as −1 before inversion).
    pub min: i32,
    /// The count at rest.
    pub centre: i32,
    /// The count at the other end (reads as +1 before inversion).
    pub max: i32,
    /// Fraction of each half's travel around the centre that reads as 0
    /// (0…0.5): a stick never rests exactly on its centre count, and a robot
    /// must not creep from that.
    #[serde(default = "default_dead_zone")]
    pub dead_zone: f64,
    /// Flip the sign: most sticks count up when pulled back or pushed right,
    /// and X_m is x forward, y left.
    #[serde(default)]
    pub invert: bool,
    /// 0 is linear; towards 1 the response is flatter near the centre
    /// (y = (1 − e)·x + e·x³), for fine control at low speed.
    #[serde(default)]
    pub expo: f64,
}

/// Dead zone when a configuration does not give one.
pub const DEFAULT_DEAD_ZONE: f64 = 0.05;

fn default_dead_zone() -> f64 {
    DEFAULT_DEAD_ZONE
}

/// A calibration that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// The counts are not in order.
    #[error("axis range must be min < centre < max, got min {min}, centre {centre}, max {max}")]
    Range {
        /// Given min.
        min: i32,
        /// Given centre.
        centre: i32,
        /// Given max.
        max: i32,
    },
    /// The dead zone is outside 0…0.5.
    #[error("dead_zone = {0} is outside 0…0.5 (a fraction of each half's travel)")]
    DeadZone(f64),
    /// The expo is outside 0…1.
    #[error("expo = {0} is outside 0…1 (0 is linear)")]
    Expo(f64),
}

impl AxisCalibration {
    /// A range with its centre in the middle, the default dead zone, no
    /// inversion and no expo.
    pub fn from_range(min: i32, max: i32) -> AxisCalibration {
        AxisCalibration {
            min,
            // In i64: the span of two extreme i32 counts overflows i32.
            centre: ((i64::from(min) + i64::from(max)) / 2) as i32,
            max,
            dead_zone: DEFAULT_DEAD_ZONE,
            invert: false,
            expo: 0.0,
        }
    }

    /// This calibration, inverted.
    pub fn inverted(self) -> AxisCalibration {
        AxisCalibration {
            invert: !self.invert,
            ..self
        }
    }

    /// Checks the numbers once, when a configuration is read.
    pub fn validate(&self) -> Result<(), CalibrationError> {
        if !(self.min < self.centre && self.centre < self.max) {
            return Err(CalibrationError::Range {
                min: self.min,
                centre: self.centre,
                max: self.max,
            });
        }
        if !(0.0..=0.5).contains(&self.dead_zone) {
            return Err(CalibrationError::DeadZone(self.dead_zone));
        }
        if !(0.0..=1.0).contains(&self.expo) {
            return Err(CalibrationError::Expo(self.expo));
        }
        Ok(())
    }

    /// The stick value for a raw count, in −1…1. Counts beyond the range
    /// read as its end; a calibration that fails [`validate`](Self::validate)
    /// reads 0, so a bad one never moves the robot.
    pub fn normalize(&self, raw: i32) -> f64 {
        if self.validate().is_err() {
            return 0.0;
        }
        let (offset, half) = if raw >= self.centre {
            (
                f64::from(raw) - f64::from(self.centre),
                f64::from(self.max) - f64::from(self.centre),
            )
        } else {
            (
                f64::from(raw) - f64::from(self.centre),
                f64::from(self.centre) - f64::from(self.min),
            )
        };
        let x = (offset / half).clamp(-1.0, 1.0);
        // Dead zone, then rescale so the output still starts at 0 and ends at 1.
        let magnitude = ((x.abs() - self.dead_zone) / (1.0 - self.dead_zone)).max(0.0);
        let shaped = (1.0 - self.expo) * magnitude + self.expo * magnitude.powi(3);
        let signed = shaped.copysign(x);
        if self.invert { -signed } else { signed }
    }
}

/// Records the extremes and the rest point of an axis while the user moves
/// it, for `operator-station devices --calibrate`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeRecorder {
    min: i32,
    max: i32,
    rest: i32,
}

impl RangeRecorder {
    /// Starts at the count the axis rests at.
    pub fn new(rest: i32) -> RangeRecorder {
        RangeRecorder {
            min: rest,
            max: rest,
            rest,
        }
    }

    /// One reading.
    pub fn observe(&mut self, raw: i32) {
        self.min = self.min.min(raw);
        self.max = self.max.max(raw);
    }

    /// The calibration seen so far, if the axis moved both ways from rest.
    pub fn calibration(&self, dead_zone: f64) -> Option<AxisCalibration> {
        let c = AxisCalibration {
            min: self.min,
            centre: self.rest,
            max: self.max,
            dead_zone,
            invert: false,
            expo: 0.0,
        };
        c.validate().ok().map(|()| c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ten_bit() -> AxisCalibration {
        AxisCalibration {
            dead_zone: 0.0,
            ..AxisCalibration::from_range(0, 1023)
        }
    }

    #[test]
    fn ends_and_centre_map_to_minus_one_zero_one() {
        let c = ten_bit();
        assert_eq!(c.centre, 511);
        assert_eq!(c.normalize(0), -1.0);
        assert_eq!(c.normalize(511), 0.0);
        assert_eq!(c.normalize(1023), 1.0);
        // Beyond the range reads as its end, never more.
        assert_eq!(c.normalize(5000), 1.0);
        assert_eq!(c.normalize(-5000), -1.0);
    }

    #[test]
    fn an_off_centre_rest_point_still_reaches_both_ends() {
        let c = AxisCalibration {
            centre: 700,
            ..ten_bit()
        };
        assert_eq!(c.normalize(700), 0.0);
        assert!((c.normalize(350) + 0.5).abs() < 1e-12);
        assert!((c.normalize(700 + 323 / 2) - (161.0 / 323.0)).abs() < 1e-12);
        assert_eq!(c.normalize(0), -1.0);
        assert_eq!(c.normalize(1023), 1.0);
    }

    #[test]
    fn dead_zone_reads_zero_and_the_rest_is_rescaled() {
        let c = AxisCalibration {
            dead_zone: 0.1,
            ..AxisCalibration::from_range(-100, 100)
        };
        assert_eq!(c.normalize(9), 0.0);
        assert_eq!(c.normalize(-10), 0.0);
        assert!((c.normalize(55) - 0.5).abs() < 1e-12);
        assert!((c.normalize(-55) + 0.5).abs() < 1e-12);
        assert_eq!(c.normalize(100), 1.0);
    }

    #[test]
    fn inversion_and_expo() {
        let c = AxisCalibration {
            dead_zone: 0.0,
            ..AxisCalibration::from_range(-100, 100)
        };
        assert_eq!(c.inverted().normalize(100), -1.0);
        assert_eq!(c.inverted().normalize(-50), 0.5);
        let e = AxisCalibration { expo: 1.0, ..c };
        assert!((e.normalize(50) - 0.125).abs() < 1e-12);
        assert_eq!(e.normalize(100), 1.0);
        let half = AxisCalibration { expo: 0.5, ..c };
        assert!((half.normalize(-50) + (0.25 + 0.0625)).abs() < 1e-12);
    }

    #[test]
    fn the_widest_range_neither_overflows_nor_leaves_minus_one_to_one() {
        let c = AxisCalibration {
            dead_zone: 0.0,
            ..AxisCalibration::from_range(i32::MIN, i32::MAX)
        };
        assert_eq!(c.centre, 0);
        assert_eq!(c.normalize(i32::MIN), -1.0);
        assert_eq!(c.normalize(i32::MAX), 1.0);
        assert_eq!(c.normalize(0), 0.0);
    }

    #[test]
    fn bad_calibrations_are_refused_and_read_zero() {
        let c = AxisCalibration {
            centre: 2000,
            ..ten_bit()
        };
        assert!(matches!(c.validate(), Err(CalibrationError::Range { .. })));
        assert_eq!(c.normalize(0), 0.0);
        let d = AxisCalibration {
            dead_zone: 0.7,
            ..ten_bit()
        };
        assert!(d.validate().unwrap_err().to_string().contains("dead_zone = 0.7"));
        let e = AxisCalibration {
            expo: -0.1,
            ..ten_bit()
        };
        assert!(matches!(e.validate(), Err(CalibrationError::Expo(_))));
        let nan = AxisCalibration {
            expo: f64::NAN,
            ..ten_bit()
        };
        assert!(nan.validate().is_err());
    }

    #[test]
    fn recorder_builds_a_calibration_once_both_ways_are_seen() {
        let mut r = RangeRecorder::new(512);
        r.observe(600);
        assert_eq!(r.calibration(0.05), None);
        r.observe(3);
        r.observe(1020);
        let c = r.calibration(0.05).unwrap();
        assert_eq!((c.min, c.centre, c.max), (3, 512, 1020));
    }
}

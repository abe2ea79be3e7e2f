//! The sonar ring as the control core sees it: where each transducer points,
//! which readings are echoes, and a filter against single-scan glitches.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// Geometry and range limits of a ring of transducers spaced evenly around
/// the robot, transducer 0 looking along the heading, numbered
/// counter-clockwise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SonarLayout {
    /// Number of transducers (16 on the seed's robot).
    pub count: usize,
    /// Distance of each transducer from the robot centre (m).
    pub mount_radius_m: f64,
    /// Shortest range the sensor reports (m).
    pub min_range_m: f64,
    /// The range a sensor reports when it hears no echo (m).
    pub max_range_m: f64,
    /// Half the beam's opening angle (rad): an echo may come from anywhere
    /// within this angle of the axis.
    pub beam_half_angle_rad: f64,
}

impl Default for SonarLayout {
    /// The seed's ring: 16 Polaroid 6500 transducers every 22.5°.
    fn default() -> Self {
        SonarLayout {
            count: 16,
            mount_radius_m: 0.2,
            min_range_m: 0.15,
            max_range_m: 10.7,
            beam_half_angle_rad: 15f64.to_radians(),
        }
    }
}

/// A reading that is an echo, placed in the robot frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Echo {
    /// Index of the transducer that heard it.
    pub sensor: usize,
    /// The echo point, from the robot centre, on the transducer's axis (the
    /// sonar cannot tell where in its cone the echo came from).
    pub point: Vector2<f64>,
    /// Where the transducer sits, from the robot centre.
    pub origin: Vector2<f64>,
    /// The range it reported, from the transducer (m).
    pub range: f64,
}

impl Echo {
    /// Distance from the robot centre to the echo point.
    pub fn distance(&self) -> f64 {
        self.point.norm()
    }

    /// The echo placed in the direction inside the beam (`half_beam` either
    /// side of the axis) closest to `bearing`: where a surface whose normal
    /// points along `bearing` reflected it, since a transducer hears a plane
    /// at its point of least incidence within the cone.
    pub fn towards(&self, bearing: f64, half_beam: f64) -> Vector2<f64> {
        let axis = self.origin.y.atan2(self.origin.x);
        let off = wrap(bearing - axis).clamp(-half_beam, half_beam);
        let dir = axis + off;
        self.origin + self.range * Vector2::new(dir.cos(), dir.sin())
    }
}

/// An angle wrapped into (−π, π].
pub fn wrap(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

impl SonarLayout {
    /// Angle between adjacent transducers (rad).
    pub fn spacing(&self) -> f64 {
        std::f64::consts::TAU / self.count as f64
    }

    /// Bearing of transducer `k` in the robot frame (rad, CCW from heading).
    pub fn bearing(&self, k: usize) -> f64 {
        self.spacing() * k as f64
    }

    /// Unit vector along transducer `k`'s axis in the robot frame.
    pub fn axis(&self, k: usize) -> Vector2<f64> {
        let b = self.bearing(k);
        Vector2::new(b.cos(), b.sin())
    }

    /// The echo heard by transducer `k`, or `None` for "no echo" and for
    /// readings that are not a finite number inside the sensor's range.
    pub fn echo(&self, k: usize, range: f64) -> Option<Echo> {
        // A reading within a centimetre of max range is the sensor's "nothing
        // heard"; treating it as an obstacle would repel from empty space.
        let heard = range.is_finite() && range >= self.min_range_m && range < self.max_range_m - 0.01;
        heard.then(|| Echo {
            sensor: k,
            point: self.axis(k) * (self.mount_radius_m + range),
            origin: self.axis(k) * self.mount_radius_m,
            range,
        })
    }

    /// Every echo of a scan, indexed by transducer. Readings beyond the
    /// layout's count are ignored; missing ones count as no echo.
    pub fn echoes(&self, ranges: &[f64]) -> Vec<Option<Echo>> {
        (0..self.count)
            .map(|k| ranges.get(k).and_then(|&r| self.echo(k, r)))
            .collect()
    }
}

/// Cleans a raw scan before any avoidance method sees it; every method gets
/// the same filtered scan.
///
/// - A median of the last three scans per transducer: rings throw single
///   wrong readings (specular multipath, cross-talk, noise spikes), and one
///   such reading at 0.3 m would kick the robot with a full-strength spring
///   for a whole DAP period. The median drops any glitch that lasts one
///   scan, at the price of one scan of latency.
/// - A near-field hold: a target that comes inside the transducer's blanking
///   distance is not heard at all, so the reading jumps from "very near" to
///   "nothing there" just when it matters most. When a transducer that last
///   heard something within [`ScanFilter::HOLD_BELOW_M`] of its blanking
///   distance suddenly hears nothing, the near reading is held for up to
///   [`ScanFilter::HOLD_FOR_S`].
#[derive(Debug, Clone, Default)]
pub struct ScanFilter {
    history: Vec<[f64; 3]>,
    held: Vec<Option<Hold>>,
}

#[derive(Debug, Clone, Copy)]
struct Hold {
    range: f64,
    age_s: f64,
}

impl ScanFilter {
    /// How far beyond the blanking distance a reading counts as near (m).
    pub const HOLD_BELOW_M: f64 = 0.25;
    /// Longest a near reading is held after its echo vanished (s).
    pub const HOLD_FOR_S: f64 = 1.0;

    /// Feeds one scan taken `dt` seconds after the previous one and returns
    /// the filtered scan. The first scan fills the history, so it passes
    /// through the median unchanged.
    pub fn apply(&mut self, layout: &SonarLayout, ranges: &[f64], dt: f64) -> Vec<f64> {
        if self.history.len() != ranges.len() {
            self.history = ranges.iter().map(|&r| [r; 3]).collect();
            self.held = vec![None; ranges.len()];
        }
        let near = layout.min_range_m + Self::HOLD_BELOW_M;
        self.history
            .iter_mut()
            .zip(self.held.iter_mut())
            .zip(ranges)
            .enumerate()
            .map(|(k, ((h, held), &r))| {
                *h = [h[1], h[2], r];
                let filtered = median3(h[0], h[1], h[2]);
                let heard = layout.echo(k, filtered).is_some();
                match held {
                    Some(hold) if !heard && hold.age_s + dt <= Self::HOLD_FOR_S => {
                        hold.age_s += dt;
                        return hold.range;
                    }
                    _ => *held = None,
                }
                if heard && filtered < near {
                    *held = Some(Hold {
                        range: filtered,
                        age_s: 0.0,
                    });
                }
                filtered
            })
            .collect()
    }

    /// Forgets the history, e.g. after the sensor was restarted.
    pub fn reset(&mut self) {
        self.history.clear();
        self.held.clear();
    }
}

/// Median of three numbers in `total_cmp` order, where a NaN sorts to an
/// end, so one NaN never wins (the DAP refuses scans with NaN anyway).
fn median3(a: f64, b: f64, c: f64) -> f64 {
    let mut v = [a, b, c];
    v.sort_by(|x, y| x.total_cmp(y));
    v[1]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn echo_points_lie_on_the_axis_beyond_the_mount() {
        let layout = SonarLayout::default();
        let e = layout.echo(4, 1.0).expect("1 m is an echo");
        // Transducer 4 of 16 looks left (90°): point (0, 1.2).
        assert!((e.point - Vector2::new(0.0, 1.2)).norm() < 1e-12);
        assert!((e.distance() - 1.2).abs() < 1e-12);
    }

    #[test]
    fn max_range_nan_and_too_short_are_no_echo() {
        let layout = SonarLayout::default();
        assert!(layout.echo(0, 10.7).is_none());
        assert!(layout.echo(0, f64::NAN).is_none());
        assert!(layout.echo(0, f64::INFINITY).is_none());
        assert!(layout.echo(0, 0.05).is_none());
        assert_eq!(layout.echoes(&[1.0, 2.0]).iter().flatten().count(), 2);
    }

    #[test]
    fn median_drops_a_one_scan_glitch() {
        let l = SonarLayout::default();
        let mut f = ScanFilter::default();
        assert_eq!(f.apply(&l, &[2.0], 0.1), vec![2.0]);
        assert_eq!(f.apply(&l, &[0.3], 0.1), vec![2.0]);
        assert_eq!(f.apply(&l, &[2.0], 0.1), vec![2.0]);
        assert_eq!(f.apply(&l, &[2.0], 0.1), vec![2.0]);
        // A lasting change comes through one scan late.
        assert_eq!(f.apply(&l, &[1.0], 0.1), vec![2.0]);
        assert_eq!(f.apply(&l, &[1.0], 0.1), vec![1.0]);
        // NaN never wins.
        assert_eq!(f.apply(&l, &[f64::NAN], 0.1), vec![1.0]);
    }

    #[test]
    fn a_target_lost_in_the_blanking_zone_is_held_for_a_while() {
        let l = SonarLayout::default();
        let mut f = ScanFilter::default();
        for r in [0.5, 0.3, 0.2, 0.2] {
            f.apply(&l, &[r], 0.25);
        }
        // Now inside the blanking distance: the sensor hears nothing.
        let max = l.max_range_m;
        assert_eq!(f.apply(&l, &[max], 0.25), vec![0.2]);
        assert_eq!(
            f.apply(&l, &[max], 0.25),
            vec![0.2],
            "median says gone, the hold keeps it"
        );
        // Held for HOLD_FOR_S = 1 s: four scans at 0.25 s in all.
        for _ in 0..3 {
            assert_eq!(f.apply(&l, &[max], 0.25), vec![0.2]);
        }
        assert_eq!(f.apply(&l, &[max], 0.25), vec![max], "released after HOLD_FOR_S");
        // A far target that leaves is not held.
        let mut f = ScanFilter::default();
        for r in [2.0, 2.0, max, max] {
            f.apply(&l, &[r], 0.25);
        }
        assert_eq!(f.apply(&l, &[max], 0.25), vec![max]);
    }
}

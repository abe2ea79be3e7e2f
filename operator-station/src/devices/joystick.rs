//! A joystick or gamepad as X_m, pure: evdev-style events (an axis's raw
//! count, a button, the end of a frame, unplugged, plugged back) and the
//! time they arrived go in; the [`Stick`] comes out. The glue in
//! [`super::evdev`] reads the device and feeds this; tests feed it by hand.
//!
//! The deadman is the safety of the whole system, so its rules are strict:
//!
//! - it is held only while the configured button is down *and* the device
//!   is connected *and* the button has been seen released since the device
//!   (re)appeared;
//! - unplugged: deadman released and the stick at zero at once, so the
//!   robot brakes;
//! - plugged back: a button already down does not count, nor does the first
//!   press. A freshly opened USB device reports its held buttons as presses
//!   in its first report, so a press right after a replug cannot be told from
//!   a hand that never let go. The button must go down → up → down: the
//!   operator releases and presses again (or presses twice). At the first
//!   open, the kernel's reading of the button is trusted: released is enough.
//! - a release counts the moment it arrives; axis moves and presses at the
//!   end of their frame (`SYN_REPORT`), as evdev frames are meant to be read.

use serde::{Deserialize, Serialize};

use super::DeviceError;
use super::calibration::{AxisCalibration, DEFAULT_DEAD_ZONE, RangeRecorder};
use super::force::ForceMode;
use crate::input::Stick;

/// The `[joystick]` table of the drive configuration: which axis is which,
/// their calibration, the deadman and the force output. Codes are evdev
/// names (`ABS_Y`, `BTN_TRIGGER`) or numbers, resolved when the device opens.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JoystickConfig {
    /// The axis that drives forward (X_m's x).
    pub forward: AxisConfig,
    /// The axis that turns left (X_m's y).
    pub left: AxisConfig,
    /// The deadman button; unset picks `BTN_TRIGGER` on a joystick (the
    /// index finger rests on it), else `BTN_TR` on a gamepad (right
    /// shoulder: the right index finger holds it while the left thumb
    /// drives the left stick), else `BTN_SOUTH`.
    pub deadman: Option<String>,
    /// How τ_b is rendered: `auto` (constant force if the device has it,
    /// else rumble, else none), `constant`, `rumble` or `off`.
    pub force: ForceMode,
    /// Effect strength per unit of |τ_b| (0…1): 1 gives the device's full
    /// force at τ_b's full scale. Lower it for a strong wheel or stick.
    pub force_gain: f64,
    /// Flip the forward component of the force: for a driver that reads the
    /// kernel's direction the other way round (check with `test-force`).
    pub invert_force_forward: bool,
    /// Flip the left component of the force, likewise.
    pub invert_force_left: bool,
}

impl Default for JoystickConfig {
    /// A typical joystick or gamepad left stick: both axes count up when
    /// pulled back or pushed right, so both are inverted for x forward, y
    /// left; ranges from the driver; the deadman picked per device.
    fn default() -> Self {
        JoystickConfig {
            forward: AxisConfig::reported("ABS_Y", true),
            left: AxisConfig::reported("ABS_X", true),
            deadman: None,
            force: ForceMode::Auto,
            force_gain: 1.0,
            invert_force_forward: false,
            invert_force_left: false,
        }
    }
}

/// One axis of `[joystick]`: its code and an [`AxisCalibration`]'s fields,
/// where `min`, `centre` and `max` may be left to the driver's reported
/// range (`operator-station devices --calibrate` measures them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisConfig {
    /// The evdev axis, e.g. `ABS_Y`.
    pub axis: String,
    /// The count at one end; unset: the driver's minimum.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<i32>,
    /// The count at rest; unset: the middle of min and max.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub centre: Option<i32>,
    /// The count at the other end; unset: the driver's maximum.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<i32>,
    /// Dead zone (0…0.5 of each half); unset: the driver's `flat` or 0.05,
    /// whichever is larger.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dead_zone: Option<f64>,
    /// Required, not defaulted: a forgotten flip drives the robot backwards.
    pub invert: bool,
    /// 0 linear … 1 cubic near the centre.
    #[serde(default)]
    pub expo: f64,
}

/// The range a driver reports for an axis (its `absinfo`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReportedRange {
    /// Minimum count.
    pub min: i32,
    /// Maximum count.
    pub max: i32,
    /// Counts around the centre the driver itself treats as noise.
    pub flat: i32,
}

impl AxisConfig {
    /// `axis` with everything from the driver.
    pub fn reported(axis: &str, invert: bool) -> AxisConfig {
        AxisConfig {
            axis: axis.to_owned(),
            min: None,
            centre: None,
            max: None,
            dead_zone: None,
            invert,
            expo: 0.0,
        }
    }

    /// The calibration on a device that reports `reported` for this axis
    /// (`None`: it reports nothing, so every count must be configured).
    pub fn calibration(&self, reported: Option<ReportedRange>) -> Result<AxisCalibration, DeviceError> {
        let err = |source| DeviceError::Calibration {
            axis: self.axis.clone(),
            source,
        };
        let min = self.min.or(reported.map(|r| r.min));
        let max = self.max.or(reported.map(|r| r.max));
        let (Some(min), Some(max)) = (min, max) else {
            return Err(DeviceError::Missing {
                device: "the device".into(),
                what: format!("range for {} (give min and max in [joystick])", self.axis),
            });
        };
        let centre = self
            .centre
            .unwrap_or_else(|| (i64::from(min) + (i64::from(max) - i64::from(min)) / 2) as i32);
        let dead_zone = self.dead_zone.unwrap_or_else(|| {
            let flat = reported.map_or(0.0, |r| f64::from(r.flat));
            let half = (f64::from(max) - f64::from(min)) / 2.0;
            let driver = if half > 0.0 { flat / half } else { 0.0 };
            driver.clamp(DEFAULT_DEAD_ZONE, 0.5)
        });
        let c = AxisCalibration {
            min,
            centre,
            max,
            dead_zone,
            invert: self.invert,
            expo: self.expo,
        };
        c.validate().map_err(err)?;
        Ok(c)
    }
}

/// One axis, resolved: its evdev code and calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisMap {
    /// evdev `ABS_*` code.
    pub code: u16,
    /// Counts to −1…1.
    pub calibration: AxisCalibration,
}

/// Everything the state machine needs, resolved against a device.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JoystickMap {
    /// X_m's x.
    pub forward: AxisMap,
    /// X_m's y.
    pub left: AxisMap,
    /// evdev `BTN_*` code of the deadman.
    pub deadman: u16,
}

/// What a device said, in evdev's terms but without evdev's types.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JoystickEvent {
    /// An absolute axis's new raw count.
    Axis {
        /// `ABS_*` code.
        code: u16,
        /// Raw count.
        value: i32,
    },
    /// A button went down (or auto-repeats) or up.
    Button {
        /// `BTN_*`/`KEY_*` code.
        code: u16,
        /// Down.
        pressed: bool,
    },
    /// `SYN_REPORT`: the frame is complete.
    Sync,
    /// The device is gone (unplugged, or reading it failed).
    Disconnected,
    /// The device is back; its current state follows as ordinary events.
    Reconnected,
}

/// Where the deadman stands, for the status and the logs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeadmanState {
    /// Held: the robot may move.
    Held,
    /// Not held.
    Released,
    /// Plugged back in: it must be released and pressed again.
    MustRepress,
}

/// The device's state as the operator should hear of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JoystickStatus {
    /// Connected; the deadman as given.
    Connected(DeadmanState),
    /// Unplugged this long ago (s).
    Unplugged {
        /// Seconds since it went.
        for_s: f64,
    },
}

/// A device's state as the kernel holds it, as events: each axis's value
/// (where the device has the axis), the deadman, and a frame end. With
/// `presses` false (restating a quiet device) a held deadman is left out: a
/// press only ever counts from an event, so restating can release the
/// deadman but never arm it.
pub fn restatement(axes: [(u16, Option<i32>); 2], deadman: (u16, bool), presses: bool) -> Vec<JoystickEvent> {
    let mut events: Vec<JoystickEvent> = axes
        .into_iter()
        .filter_map(|(code, value)| value.map(|value| JoystickEvent::Axis { code, value }))
        .collect();
    let (code, pressed) = deadman;
    if presses || !pressed {
        events.push(JoystickEvent::Button { code, pressed });
    }
    events.push(JoystickEvent::Sync);
    events
}

/// The joystick's state machine. Time is seconds on any clock the caller
/// keeps steady; it only dates the state changes.
#[derive(Debug, Clone)]
pub struct JoystickState {
    map: JoystickMap,
    connected: bool,
    since_s: f64,
    forward: Option<i32>,
    left: Option<i32>,
    pending_forward: Option<i32>,
    pending_left: Option<i32>,
    pending_press: bool,
    button_down: bool,
    armed: bool,
    after_replug: bool,
}

impl JoystickState {
    /// A device just opened for the first time at `now_s`; feed its current
    /// state (axes, the deadman button, a `Sync`) next.
    pub fn new(map: JoystickMap, now_s: f64) -> JoystickState {
        JoystickState {
            map,
            connected: true,
            since_s: now_s,
            forward: None,
            left: None,
            pending_forward: None,
            pending_left: None,
            pending_press: false,
            button_down: false,
            armed: false,
            after_replug: false,
        }
    }

    /// The map in use.
    pub fn map(&self) -> &JoystickMap {
        &self.map
    }

    /// Applies one event that arrived at `now_s`.
    pub fn handle(&mut self, now_s: f64, event: JoystickEvent) {
        match event {
            JoystickEvent::Disconnected => {
                let map = self.map;
                *self = JoystickState {
                    connected: false,
                    after_replug: true,
                    ..JoystickState::new(map, now_s)
                };
            }
            JoystickEvent::Reconnected => {
                if !self.connected {
                    self.connected = true;
                    self.since_s = now_s;
                }
            }
            _ if !self.connected => {}
            JoystickEvent::Axis { code, value } => {
                if code == self.map.forward.code {
                    self.pending_forward = Some(value);
                }
                if code == self.map.left.code {
                    self.pending_left = Some(value);
                }
            }
            JoystickEvent::Button { code, pressed } if code == self.map.deadman => {
                if pressed {
                    self.pending_press = true;
                } else {
                    // A release stops the robot now, not at the frame's end.
                    // After a replug only a real down → up arms the deadman.
                    if self.button_down || !self.after_replug {
                        self.armed = true;
                    }
                    self.button_down = false;
                    self.pending_press = false;
                }
            }
            JoystickEvent::Button { .. } => {}
            JoystickEvent::Sync => {
                if let Some(v) = self.pending_forward.take() {
                    self.forward = Some(v);
                }
                if let Some(v) = self.pending_left.take() {
                    self.left = Some(v);
                }
                if std::mem::take(&mut self.pending_press) {
                    self.button_down = true;
                }
            }
        }
    }

    /// The stick now: zero and no deadman while unplugged; an axis not yet
    /// reported reads 0.
    pub fn stick(&self) -> Stick {
        if !self.connected {
            return Stick::default();
        }
        let read = |axis: &AxisMap, raw: Option<i32>| raw.map_or(0.0, |r| axis.calibration.normalize(r));
        Stick {
            x_m: nalgebra::Vector2::new(read(&self.map.forward, self.forward), read(&self.map.left, self.left)),
            deadman: self.armed && self.button_down,
        }
    }

    /// Connected, or how long ago it went.
    pub fn status(&self, now_s: f64) -> JoystickStatus {
        if !self.connected {
            return JoystickStatus::Unplugged {
                for_s: (now_s - self.since_s).max(0.0),
            };
        }
        JoystickStatus::Connected(match (self.armed, self.button_down) {
            (true, true) => DeadmanState::Held,
            (false, _) if self.after_replug => DeadmanState::MustRepress,
            _ => DeadmanState::Released,
        })
    }
}

/// What `operator-station devices --calibrate` records: each axis's range
/// and rest count, and the first button pressed (the deadman to suggest).
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationRecorder {
    axes: Vec<(u16, RangeRecorder)>,
    first_button: Option<u16>,
}

/// The axes of the snippet [`CalibrationRecorder::snippet`] writes.
#[derive(Debug, Clone, PartialEq)]
pub struct SnippetAxes<'a> {
    /// Code and name of the forward axis, and whether it is inverted.
    pub forward: (u16, &'a str, bool),
    /// Code and name of the left axis, and whether it is inverted.
    pub left: (u16, &'a str, bool),
    /// The dead zone to write.
    pub dead_zone: f64,
}

impl CalibrationRecorder {
    /// Starts from each axis's count at rest.
    pub fn new(rest: impl IntoIterator<Item = (u16, i32)>) -> CalibrationRecorder {
        CalibrationRecorder {
            axes: rest
                .into_iter()
                .map(|(code, v)| (code, RangeRecorder::new(v)))
                .collect(),
            first_button: None,
        }
    }

    /// One event.
    pub fn observe(&mut self, event: &JoystickEvent) {
        match *event {
            JoystickEvent::Axis { code, value } => {
                if let Some((_, r)) = self.axes.iter_mut().find(|(c, _)| *c == code) {
                    r.observe(value);
                }
            }
            JoystickEvent::Button { code, pressed: true } if self.first_button.is_none() => {
                self.first_button = Some(code);
            }
            _ => {}
        }
    }

    /// The first button pressed, if any.
    pub fn first_button(&self) -> Option<u16> {
        self.first_button
    }

    /// The calibration seen so far for `code`, if it moved both ways.
    pub fn calibration(&self, code: u16, dead_zone: f64) -> Option<AxisCalibration> {
        self.axes
            .iter()
            .find(|(c, _)| *c == code)
            .and_then(|(_, r)| r.calibration(dead_zone))
    }

    /// A `[joystick]` TOML snippet for the two axes and the deadman, or the
    /// names of the axes that did not move both ways from rest.
    pub fn snippet(&self, axes: &SnippetAxes<'_>, deadman: Option<&str>) -> Result<String, Vec<String>> {
        let mut text = String::from("[joystick]\n");
        if let Some(name) = deadman {
            text.push_str(&format!("deadman = \"{name}\"\n"));
        }
        let mut missing = Vec::new();
        for (table, (code, name, invert)) in [("forward", axes.forward), ("left", axes.left)] {
            match self.calibration(code, axes.dead_zone) {
                Some(c) => text.push_str(&format!(
                    "\n[joystick.{table}]\naxis = \"{name}\"\nmin = {}\ncentre = {}\nmax = {}\ndead_zone = {}\ninvert = {invert}\nexpo = 0.0\n",
                    c.min, c.centre, c.max, axes.dead_zone
                )),
                None => missing.push(name.to_owned()),
            }
        }
        if missing.is_empty() { Ok(text) } else { Err(missing) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ABS_X: u16 = 0x00;
    const ABS_Y: u16 = 0x01;
    const ABS_RZ: u16 = 0x05;
    const BTN_TRIGGER: u16 = 0x120;
    const BTN_THUMB: u16 = 0x121;

    fn map() -> JoystickMap {
        let cal = |invert| AxisCalibration {
            dead_zone: 0.0,
            invert,
            ..AxisCalibration::from_range(0, 1000)
        };
        JoystickMap {
            forward: AxisMap {
                code: ABS_Y,
                calibration: cal(true),
            },
            left: AxisMap {
                code: ABS_X,
                calibration: cal(true),
            },
            deadman: BTN_TRIGGER,
        }
    }

    fn feed(j: &mut JoystickState, t: f64, events: &[JoystickEvent]) {
        for e in events {
            j.handle(t, *e);
        }
    }

    fn axis(code: u16, value: i32) -> JoystickEvent {
        JoystickEvent::Axis { code, value }
    }

    fn button(code: u16, pressed: bool) -> JoystickEvent {
        JoystickEvent::Button { code, pressed }
    }

    use JoystickEvent::{Disconnected, Reconnected, Sync};

    /// A first open with the deadman up, as the glue feeds it.
    fn opened() -> JoystickState {
        let mut j = JoystickState::new(map(), 0.0);
        feed(
            &mut j,
            0.0,
            &[axis(ABS_Y, 500), axis(ABS_X, 500), button(BTN_TRIGGER, false), Sync],
        );
        j
    }

    #[test]
    fn pushing_forward_and_left_reads_positive_through_the_inverted_axes() {
        let mut j = opened();
        assert_eq!(j.stick(), Stick::default());
        // Stick pushed away (ABS_Y counts down) and to the left (ABS_X down).
        feed(&mut j, 0.1, &[axis(ABS_Y, 0), axis(ABS_X, 250), Sync]);
        let s = j.stick();
        assert_eq!(s.x_m.x, 1.0);
        assert!((s.x_m.y - 0.5).abs() < 1e-12, "{s:?}");
        // Pulled back and right.
        feed(&mut j, 0.2, &[axis(ABS_Y, 1000), axis(ABS_X, 1000), Sync]);
        assert_eq!((j.stick().x_m.x, j.stick().x_m.y), (-1.0, -1.0));
        // Other axes do nothing.
        feed(&mut j, 0.3, &[axis(ABS_RZ, 0), Sync]);
        assert_eq!(j.stick().x_m.x, -1.0);
    }

    #[test]
    fn axis_moves_take_effect_at_the_end_of_their_frame() {
        let mut j = opened();
        j.handle(0.1, axis(ABS_Y, 0));
        assert_eq!(j.stick().x_m.x, 0.0, "half a frame is not applied");
        j.handle(0.1, Sync);
        assert_eq!(j.stick().x_m.x, 1.0);
    }

    #[test]
    fn an_axis_not_yet_reported_reads_zero() {
        let mut j = JoystickState::new(map(), 0.0);
        feed(&mut j, 0.0, &[axis(ABS_X, 0), Sync]);
        assert_eq!(j.stick().x_m.x, 0.0);
        assert_eq!(j.stick().x_m.y, 1.0);
    }

    #[test]
    fn the_deadman_holds_while_pressed_and_releases_at_once() {
        let mut j = opened();
        assert_eq!(j.status(0.0), JoystickStatus::Connected(DeadmanState::Released));
        j.handle(0.1, button(BTN_TRIGGER, true));
        assert!(!j.stick().deadman, "a press counts at the frame's end");
        j.handle(0.1, Sync);
        assert!(j.stick().deadman);
        assert_eq!(j.status(0.1), JoystickStatus::Connected(DeadmanState::Held));
        // Another button is not the deadman.
        feed(&mut j, 0.2, &[button(BTN_THUMB, false), Sync]);
        assert!(j.stick().deadman);
        // The release counts before the frame ends.
        j.handle(0.3, button(BTN_TRIGGER, false));
        assert!(!j.stick().deadman);
        feed(&mut j, 0.4, &[button(BTN_TRIGGER, true), Sync]);
        assert!(j.stick().deadman, "pressed again");
    }

    /// A release and a return to centre lost when the kernel dropped events
    /// (SYN_DROPPED) are restated from its state while the stick is still;
    /// a restated press never arms.
    #[test]
    fn restating_a_quiet_device_releases_what_was_lost_and_never_arms() {
        let mut j = opened();
        feed(&mut j, 0.1, &[axis(ABS_Y, 0), button(BTN_TRIGGER, true), Sync]);
        assert!(j.stick().deadman && j.stick().x_m.x == 1.0);
        // The kernel says: centred, trigger up.
        let lost = restatement([(ABS_Y, Some(500)), (ABS_X, Some(500))], (BTN_TRIGGER, false), false);
        feed(&mut j, 0.2, &lost);
        assert_eq!(j.stick(), Stick::default());
        // The kernel says the trigger is down again: restated, it counts for nothing.
        let held = restatement([(ABS_Y, Some(0)), (ABS_X, None)], (BTN_TRIGGER, true), false);
        assert_eq!(held, vec![axis(ABS_Y, 0), Sync]);
        feed(&mut j, 0.3, &held);
        assert!(!j.stick().deadman, "a restated press does not arm");
        // On open the press is stated, as the state machine expects.
        let first = restatement([(ABS_Y, None), (ABS_X, None)], (BTN_TRIGGER, true), true);
        assert_eq!(first, vec![button(BTN_TRIGGER, true), Sync]);
    }

    #[test]
    fn a_deadman_held_at_the_first_open_counts_only_after_a_release() {
        let mut j = JoystickState::new(map(), 0.0);
        feed(&mut j, 0.0, &[button(BTN_TRIGGER, true), Sync]);
        assert!(!j.stick().deadman);
        feed(&mut j, 0.5, &[button(BTN_TRIGGER, false), Sync]);
        feed(&mut j, 0.6, &[button(BTN_TRIGGER, true), Sync]);
        assert!(j.stick().deadman);
    }

    #[test]
    fn unplugging_releases_the_deadman_and_zeroes_the_stick() {
        let mut j = opened();
        feed(&mut j, 1.0, &[axis(ABS_Y, 0), button(BTN_TRIGGER, true), Sync]);
        assert!(j.stick().deadman && j.stick().x_m.x == 1.0);
        j.handle(2.0, Disconnected);
        assert_eq!(j.stick(), Stick::default());
        assert_eq!(j.status(2.5), JoystickStatus::Unplugged { for_s: 0.5 });
        // Stray events of a dead device change nothing.
        feed(&mut j, 2.1, &[axis(ABS_Y, 0), button(BTN_TRIGGER, true), Sync]);
        assert_eq!(j.stick(), Stick::default());
    }

    #[test]
    fn after_a_replug_a_held_deadman_needs_release_and_press() {
        let mut j = opened();
        feed(&mut j, 1.0, &[axis(ABS_Y, 0), button(BTN_TRIGGER, true), Sync]);
        j.handle(2.0, Disconnected);
        // Back, with the hand still on the trigger: the first report says pressed.
        feed(
            &mut j,
            3.0,
            &[
                Reconnected,
                axis(ABS_Y, 0),
                axis(ABS_X, 500),
                button(BTN_TRIGGER, true),
                Sync,
            ],
        );
        assert_eq!(j.stick().x_m.x, 1.0, "the stick reads again");
        assert!(!j.stick().deadman, "a held button is no fresh press");
        assert_eq!(j.status(3.0), JoystickStatus::Connected(DeadmanState::MustRepress));
        feed(&mut j, 3.5, &[button(BTN_TRIGGER, false), Sync]);
        assert!(!j.stick().deadman);
        feed(&mut j, 3.6, &[button(BTN_TRIGGER, true), Sync]);
        assert!(j.stick().deadman, "released and pressed again");
    }

    #[test]
    fn after_a_replug_with_the_deadman_up_the_first_press_does_not_count() {
        let mut j = opened();
        feed(&mut j, 1.0, &[button(BTN_TRIGGER, true), Sync]);
        j.handle(2.0, Disconnected);
        feed(&mut j, 3.0, &[Reconnected, button(BTN_TRIGGER, false), Sync]);
        assert_eq!(j.status(3.0), JoystickStatus::Connected(DeadmanState::MustRepress));
        // A press right after the replug may be the hand that never let go.
        feed(&mut j, 3.01, &[button(BTN_TRIGGER, true), Sync]);
        assert!(!j.stick().deadman);
        feed(&mut j, 3.2, &[button(BTN_TRIGGER, false), Sync]);
        feed(&mut j, 3.3, &[button(BTN_TRIGGER, true), Sync]);
        assert!(j.stick().deadman);
        // And once armed it stays armed until the next unplug.
        feed(
            &mut j,
            3.4,
            &[button(BTN_TRIGGER, false), button(BTN_TRIGGER, true), Sync],
        );
        assert!(j.stick().deadman);
    }

    #[test]
    fn the_state_before_a_replug_does_not_leak_into_after() {
        let mut j = opened();
        feed(&mut j, 1.0, &[axis(ABS_Y, 0), Sync]);
        j.handle(1.0, axis(ABS_X, 0)); // half a frame when the cable went
        j.handle(2.0, Disconnected);
        feed(&mut j, 3.0, &[Reconnected, Sync]);
        assert_eq!(j.stick().x_m, nalgebra::Vector2::zeros());
        // A second Reconnected does not re-date the connection.
        j.handle(4.0, Reconnected);
        assert!(matches!(j.status(4.0), JoystickStatus::Connected(_)));
    }

    #[test]
    fn axis_config_takes_the_drivers_range_and_flat_unless_given() {
        let range = ReportedRange {
            min: 0,
            max: 1023,
            flat: 63,
        };
        let reported = Some(range);
        let c = AxisConfig::reported("ABS_Y", true).calibration(reported).unwrap();
        assert_eq!((c.min, c.centre, c.max, c.invert), (0, 511, 1023, true));
        // flat 63 of a 511.5 half is 12 %, more than the 5 % default.
        assert!((c.dead_zone - 63.0 / 511.5).abs() < 1e-12, "{}", c.dead_zone);
        let small_flat = Some(ReportedRange { flat: 0, ..range });
        let c = AxisConfig::reported("ABS_Y", true).calibration(small_flat).unwrap();
        assert_eq!(c.dead_zone, DEFAULT_DEAD_ZONE);
        let given = AxisConfig {
            min: Some(10),
            centre: Some(600),
            max: Some(1000),
            dead_zone: Some(0.1),
            expo: 0.3,
            ..AxisConfig::reported("ABS_Y", false)
        };
        let c = given.calibration(reported).unwrap();
        assert_eq!((c.min, c.centre, c.max, c.dead_zone, c.expo), (10, 600, 1000, 0.1, 0.3));
        // A signed range centres on 0 without overflow.
        let wide = Some(ReportedRange {
            min: i32::MIN,
            max: i32::MAX,
            flat: 0,
        });
        assert_eq!(
            AxisConfig::reported("ABS_X", false).calibration(wide).unwrap().centre,
            -1
        );
    }

    #[test]
    fn bad_axis_configs_name_the_axis() {
        let e = AxisConfig {
            centre: Some(5000),
            ..AxisConfig::reported("ABS_Y", true)
        }
        .calibration(Some(ReportedRange {
            min: 0,
            max: 1023,
            flat: 0,
        }))
        .unwrap_err()
        .to_string();
        assert!(e.contains("ABS_Y") && e.contains("min < centre < max"), "{e}");
        let e = AxisConfig::reported("ABS_RZ", false)
            .calibration(None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("ABS_RZ") && e.contains("min and max"), "{e}");
    }

    #[test]
    fn the_config_table_parses_and_invert_is_required() {
        let c: JoystickConfig = toml::from_str(
            "deadman = \"BTN_TL\"\nforce = \"rumble\"\nforce_gain = 0.5\n\
             [forward]\naxis = \"ABS_RY\"\ninvert = true\nexpo = 0.2\n\
             [left]\naxis = \"ABS_RX\"\nmin = 0\nmax = 255\ninvert = false\n",
        )
        .unwrap();
        assert_eq!(c.deadman.as_deref(), Some("BTN_TL"));
        assert_eq!(c.force, ForceMode::Rumble);
        assert_eq!((c.forward.axis.as_str(), c.forward.expo), ("ABS_RY", 0.2));
        assert_eq!((c.left.min, c.left.max), (Some(0), Some(255)));
        let e = toml::from_str::<JoystickConfig>("[forward]\naxis = \"ABS_Y\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("invert"), "{e}");
        assert!(toml::from_str::<JoystickConfig>("deadmen = \"BTN_TL\"\n").is_err());
        assert_eq!(toml::from_str::<JoystickConfig>("").unwrap(), JoystickConfig::default());
    }

    #[test]
    fn the_calibration_recorder_writes_a_snippet_that_parses_back() {
        let mut r = CalibrationRecorder::new([(ABS_X, 130), (ABS_Y, 120)]);
        let axes = SnippetAxes {
            forward: (ABS_Y, "ABS_Y", true),
            left: (ABS_X, "ABS_X", true),
            dead_zone: 0.05,
        };
        for v in [0, 255] {
            r.observe(&axis(ABS_Y, v));
        }
        r.observe(&axis(ABS_X, 3));
        // X moved one way only.
        assert_eq!(r.snippet(&axes, None), Err(vec!["ABS_X".to_owned()]));
        r.observe(&axis(ABS_X, 250));
        r.observe(&button(BTN_THUMB, false));
        r.observe(&button(BTN_TRIGGER, true));
        r.observe(&button(BTN_THUMB, true));
        assert_eq!(r.first_button(), Some(BTN_TRIGGER));
        let text = r.snippet(&axes, Some("BTN_TRIGGER")).unwrap();
        #[derive(Deserialize)]
        struct File {
            joystick: JoystickConfig,
        }
        let f: File = toml::from_str(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
        let j = f.joystick;
        assert_eq!(j.deadman.as_deref(), Some("BTN_TRIGGER"));
        assert_eq!(
            (j.forward.min, j.forward.centre, j.forward.max),
            (Some(0), Some(120), Some(255))
        );
        assert_eq!((j.left.min, j.left.centre, j.left.max), (Some(3), Some(130), Some(250)));
        assert!(j.forward.invert && j.left.invert);
        let c = j.forward.calibration(None).unwrap();
        assert_eq!(c.normalize(0), 1.0, "inverted: the far end is forward");
    }
}

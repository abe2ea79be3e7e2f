//! τ_b as a Linux force-feedback effect, pure: the mapping to an
//! `FF_CONSTANT` direction and level (or a rumble's two motors), and when
//! to tell the device.
//!
//! # Direction
//!
//! τ_b is in the joystick frame, x forward (away from the operator), y left.
//! The kernel encodes a direction as a u16 turning counter-clockwise from
//! "down": 0x0000 down, 0x4000 left, 0x8000 up, 0xC000 right
//! (`struct ff_effect` in `linux/input.h`). "Up" on a stick is away from
//! the operator, so **forward is 0x8000**, left 0x4000, back 0x0000 and
//! right 0xC000: kernel = 180° − φ, with φ = atan2(τ_y, τ_x) the angle from
//! forward towards left. We read the direction as the way the force pushes
//! the stick, as SDL's Linux backend does. Drivers do not all agree (some
//! scale or mirror by direction: hid-tmff2 issue 53), hence the
//! `invert_force_forward` / `invert_force_left` switches and `operator-station
//! test-force --direction 0`, which must push the stick forward.
//!
//! # Update rate
//!
//! Each update is one `EVIOCSFF` ioctl (upload with the effect's id), and
//! the kernel puts no limit of its own on how often it may come. What a
//! device can take is set by its driver and bus:
//!
//! - most gamepads and low-cost FF sticks are "memoryless" (`ff-memless`:
//!   xpad, hid-sony/playstation, hid-lgff, hid-tmff …): an upload re-arms a
//!   kernel timer and the driver sends one output report on the next jiffy
//!   (1–4 ms). Those reports go over a USB interrupt endpoint polled every
//!   1–8 ms (typically 4–8 ms for full-speed gamepads), and drivers such as
//!   xpad keep one report in flight and only send the newest of those queued
//!   meanwhile, so updates faster than that are merged, not felt.
//! - `ff-memless` keeps 8 bits of a constant force's level (it shifts the
//!   i16 right by 8) and whole degrees of its direction.
//!
//! So: at most [`UpdatePolicy::min_interval_s`] = 10 ms between updates
//! (≤ 100 Hz, within every USB device's reach and 5× the default 50 ms GPP
//! period, so a new τ_b is never held back), only when the level moves by
//! more than what `ff-memless` keeps (256 of 32767) or the direction by 1°,
//! and at least every [`UpdatePolicy::refresh_s`] = 100 ms. The refresh
//! matters because every effect is uploaded with a finite replay length of
//! [`EFFECT_LENGTH_MS`] = 500 ms, which each update restarts: if this
//! process stalls, the kernel ends the force by itself within half a second.
//! (If the process dies, closing the device file erases its effects.)
//!
//! # Stopping
//!
//! The force is stopped when feedback is stale (the link's fade reaches 0),
//! when the sink is released, when the GPP stops rendering for
//! [`UpdatePolicy::hold_s`], and erased (by the glue) on exit and unplug.

use serde::{Deserialize, Serialize};

use crate::link::Torque;

/// How τ_b is rendered, as configured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ForceMode {
    /// A constant force if the device has one, else rumble, else none.
    #[default]
    Auto,
    /// A directional constant force (`FF_CONSTANT`); an error without one.
    Constant,
    /// The two rumble motors, strength following |τ_b| (`FF_RUMBLE`).
    Rumble,
    /// No force output.
    Off,
}

/// The effect type a device renders τ_b with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ForceKind {
    /// `FF_CONSTANT`: direction and level.
    Constant,
    /// `FF_RUMBLE`: strong and weak motor, no direction.
    Rumble,
}

impl ForceMode {
    /// The kind to use on a device with these capabilities: `Ok(None)` for
    /// none, `Err` with what is missing when the configured kind is absent.
    pub fn choose(self, has_constant: bool, has_rumble: bool) -> Result<Option<ForceKind>, &'static str> {
        match self {
            ForceMode::Off => Ok(None),
            ForceMode::Auto if has_constant => Ok(Some(ForceKind::Constant)),
            ForceMode::Auto if has_rumble => Ok(Some(ForceKind::Rumble)),
            ForceMode::Auto => Ok(None),
            ForceMode::Constant if has_constant => Ok(Some(ForceKind::Constant)),
            ForceMode::Constant => Err("FF_CONSTANT force feedback"),
            ForceMode::Rumble if has_rumble => Ok(Some(ForceKind::Rumble)),
            ForceMode::Rumble => Err("FF_RUMBLE force feedback"),
        }
    }
}

/// One effect's parameters, in the kernel's units.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FfEffect {
    /// `FF_CONSTANT`.
    Constant {
        /// Kernel direction (see the module doc).
        direction: u16,
        /// 0…32767; never negative here, the direction carries the sign.
        level: i16,
    },
    /// `FF_RUMBLE`.
    Rumble {
        /// The heavy motor, 0…65535.
        strong: u16,
        /// The light motor, 0…65535.
        weak: u16,
    },
}

impl FfEffect {
    /// Nothing to feel.
    pub fn is_zero(&self) -> bool {
        match *self {
            FfEffect::Constant { level, .. } => level == 0,
            FfEffect::Rumble { strong, weak } => strong == 0 && weak == 0,
        }
    }
}

/// Replay length every effect is uploaded with (ms); each update restarts it.
pub const EFFECT_LENGTH_MS: u16 = 500;

/// Full scale of a constant force's level.
pub const LEVEL_MAX: i16 = i16::MAX;

/// τ_b to effect parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceMapping {
    /// Effect strength per unit |τ_b| (0…1).
    pub gain: f64,
    /// Mirror the forward component.
    pub invert_forward: bool,
    /// Mirror the left component.
    pub invert_left: bool,
}

impl Default for ForceMapping {
    fn default() -> Self {
        ForceMapping {
            gain: 1.0,
            invert_forward: false,
            invert_left: false,
        }
    }
}

impl ForceMapping {
    /// The effect for `torque`: zero when the fade has reached 0 or τ_b is
    /// not a number.
    pub fn effect(&self, kind: ForceKind, torque: &Torque) -> FfEffect {
        let [mut x, mut y] = torque.tau;
        if self.invert_forward {
            x = -x;
        }
        if self.invert_left {
            y = -y;
        }
        let gain = if self.gain.is_finite() {
            self.gain.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let magnitude = if torque.fade > 0.0 && x.is_finite() && y.is_finite() {
            (x.hypot(y) * gain).clamp(0.0, 1.0)
        } else {
            0.0
        };
        match kind {
            ForceKind::Constant => {
                let level = (magnitude * f64::from(LEVEL_MAX)).round() as i16;
                FfEffect::Constant {
                    direction: if level == 0 { 0 } else { kernel_direction(x, y) },
                    level,
                }
            }
            ForceKind::Rumble => {
                // The heavy motor is the weight of the force; the light
                // one buzzes only while τ_b is at its limit (saturated),
                // the one cue rumble can add to a force that has no direction.
                let strong = (magnitude * f64::from(u16::MAX)).round() as u16;
                FfEffect::Rumble {
                    strong,
                    weak: if torque.saturated { strong } else { 0 },
                }
            }
        }
    }
}

/// The kernel direction of a force along (`forward`, `left`): 0x8000 is
/// forward, 0x4000 left, 0 back, 0xC000 right.
pub fn kernel_direction(forward: f64, left: f64) -> u16 {
    use std::f64::consts::{PI, TAU};
    if !(forward.is_finite() && left.is_finite()) || (forward == 0.0 && left == 0.0) {
        return 0;
    }
    let phi = left.atan2(forward);
    let kernel = (PI - phi).rem_euclid(TAU);
    ((kernel / TAU * 65536.0).round() as u32 % 65536) as u16
}

/// The angle of a kernel direction between two directions, in kernel units
/// (0…0x8000).
fn angular_distance(a: u16, b: u16) -> u16 {
    let d = a.wrapping_sub(b);
    d.min(d.wrapping_neg())
}

/// When the device is told.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdatePolicy {
    /// Least time between two updates (s): 10 ms, ≤ 100 Hz.
    pub min_interval_s: f64,
    /// An unchanged force is re-sent this often (s), well inside
    /// [`EFFECT_LENGTH_MS`].
    pub refresh_s: f64,
    /// No torque rendered for this long (s) and the force stops: the GPP
    /// loop has stalled or ended without releasing. Two GPP periods of the
    /// slowest profile (250 ms).
    pub hold_s: f64,
    /// A level change smaller than this is not sent (256: what
    /// `ff-memless` keeps of an i16 level).
    pub level_step: i16,
    /// A direction change smaller than this is not sent (182 ≈ 1°).
    pub direction_step: u16,
    /// A rumble change smaller than this is not sent (1/256 of full).
    pub rumble_step: u16,
}

impl Default for UpdatePolicy {
    fn default() -> Self {
        UpdatePolicy {
            min_interval_s: 0.010,
            refresh_s: 0.100,
            hold_s: 0.5,
            level_step: 256,
            direction_step: 182,
            rumble_step: 256,
        }
    }
}

impl UpdatePolicy {
    fn differs(&self, a: &FfEffect, b: &FfEffect) -> bool {
        match (*a, *b) {
            (
                FfEffect::Constant {
                    direction: da,
                    level: la,
                },
                FfEffect::Constant {
                    direction: db,
                    level: lb,
                },
            ) => la.abs_diff(lb) >= self.level_step.unsigned_abs() || angular_distance(da, db) >= self.direction_step,
            (FfEffect::Rumble { strong: sa, weak: wa }, FfEffect::Rumble { strong: sb, weak: wb }) => {
                sa.abs_diff(sb) >= self.rumble_step || wa.abs_diff(wb) >= self.rumble_step
            }
            _ => true,
        }
    }
}

/// The newest torque the GPP rendered, and when (s, the updater's clock).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rendered {
    /// τ_b with its fade.
    pub torque: Torque,
    /// When it was rendered.
    pub at_s: f64,
}

/// What to do to the device now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FfCommand {
    /// Upload (first time) or update the effect, then play it.
    Set(FfEffect),
    /// Stop playing it (it stays uploaded).
    Stop,
}

/// Decides, tick by tick, what the device must be told. Call
/// [`step`](Self::step) at a steady rate (the glue: every 10 ms).
#[derive(Debug, Clone)]
pub struct ForceUpdater {
    kind: ForceKind,
    mapping: ForceMapping,
    policy: UpdatePolicy,
    /// The effect last set and when; `None` once stopped.
    playing: Option<(FfEffect, f64)>,
    last_command_s: Option<f64>,
}

impl ForceUpdater {
    /// Nothing playing yet.
    pub fn new(kind: ForceKind, mapping: ForceMapping, policy: UpdatePolicy) -> ForceUpdater {
        ForceUpdater {
            kind,
            mapping,
            policy,
            playing: None,
            last_command_s: None,
        }
    }

    /// The effect kind.
    pub fn kind(&self) -> ForceKind {
        self.kind
    }

    /// A force is playing.
    pub fn playing(&self) -> bool {
        self.playing.is_some()
    }

    /// The command for `now_s`, given the newest rendering (`None`:
    /// released, or nothing rendered yet).
    pub fn step(&mut self, now_s: f64, latest: Option<&Rendered>) -> Option<FfCommand> {
        let target = latest
            .filter(|r| now_s - r.at_s <= self.policy.hold_s)
            .map(|r| self.mapping.effect(self.kind, &r.torque))
            .filter(|e| !e.is_zero());
        let Some(target) = target else {
            // Stopping is never rate-limited.
            return self.playing.take().map(|_| {
                self.last_command_s = Some(now_s);
                FfCommand::Stop
            });
        };
        // A hair under the interval still counts: ticks on a float clock.
        let since = |t: f64| now_s - t + 1e-9;
        if self
            .last_command_s
            .is_some_and(|t| since(t) < self.policy.min_interval_s)
        {
            return None;
        }
        let due = match self.playing {
            None => true,
            Some((sent, at)) => self.policy.differs(&sent, &target) || since(at) >= self.policy.refresh_s,
        };
        if !due {
            return None;
        }
        self.playing = Some((target, now_s));
        self.last_command_s = Some(now_s);
        Some(FfCommand::Set(target))
    }

    /// The device went away (or an update failed): its effects are gone, so
    /// the next force is set afresh.
    pub fn lost(&mut self) {
        self.playing = None;
        self.last_command_s = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn torque(x: f64, y: f64) -> Torque {
        Torque {
            tau: [x, y],
            saturated: false,
            fade: 1.0,
        }
    }

    fn constant(t: &Torque) -> FfEffect {
        ForceMapping::default().effect(ForceKind::Constant, t)
    }

    #[test]
    fn forward_is_the_kernels_up_and_left_its_left() {
        assert_eq!(kernel_direction(1.0, 0.0), 0x8000, "forward = up");
        assert_eq!(kernel_direction(0.0, 1.0), 0x4000, "left");
        assert_eq!(kernel_direction(-1.0, 0.0), 0x0000, "back = down");
        assert_eq!(kernel_direction(-1.0, -0.0), 0x0000, "back, from below the axis");
        assert_eq!(kernel_direction(0.0, -1.0), 0xC000, "right");
        assert_eq!(kernel_direction(1.0, 1.0), 0x6000, "forward-left, between up and left");
        assert_eq!(kernel_direction(1.0, -1.0), 0xA000, "forward-right");
        assert_eq!(kernel_direction(-1.0, -1.0), 0xE000, "back-right");
        assert_eq!(kernel_direction(f64::NAN, 1.0), 0);
    }

    #[test]
    fn the_level_follows_the_length_of_tau_times_the_gain() {
        assert_eq!(
            constant(&torque(0.6, 0.8)),
            FfEffect::Constant {
                direction: kernel_direction(0.6, 0.8),
                level: LEVEL_MAX
            }
        );
        let FfEffect::Constant { level, direction } = constant(&torque(0.0, -0.5)) else {
            unreachable!("a constant mapping gives a constant effect")
        };
        assert_eq!((level, direction), (16384, 0xC000));
        let half = ForceMapping {
            gain: 0.5,
            ..ForceMapping::default()
        };
        assert_eq!(
            half.effect(ForceKind::Constant, &torque(1.0, 0.0)),
            FfEffect::Constant {
                direction: 0x8000,
                level: 16384
            }
        );
        // Beyond full scale is full scale; a gain outside 0…1 is clamped.
        let loud = ForceMapping {
            gain: 7.0,
            ..ForceMapping::default()
        };
        assert_eq!(
            loud.effect(ForceKind::Constant, &torque(2.0, 0.0)),
            FfEffect::Constant {
                direction: 0x8000,
                level: LEVEL_MAX
            }
        );
    }

    #[test]
    fn no_fade_or_no_number_is_no_force() {
        let stale = Torque {
            fade: 0.0,
            ..torque(0.5, 0.0)
        };
        assert!(constant(&stale).is_zero());
        assert!(constant(&torque(f64::NAN, 0.5)).is_zero());
        assert!(constant(&torque(f64::INFINITY, 0.0)).is_zero());
        assert_eq!(
            constant(&torque(0.0, 0.0)),
            FfEffect::Constant { direction: 0, level: 0 }
        );
        let nan_gain = ForceMapping {
            gain: f64::NAN,
            ..ForceMapping::default()
        };
        assert!(nan_gain.effect(ForceKind::Rumble, &torque(1.0, 0.0)).is_zero());
    }

    #[test]
    fn inversion_mirrors_one_component() {
        let m = ForceMapping {
            invert_forward: true,
            ..ForceMapping::default()
        };
        assert_eq!(
            m.effect(ForceKind::Constant, &torque(1.0, 0.0)),
            FfEffect::Constant {
                direction: 0x0000,
                level: LEVEL_MAX
            }
        );
        let m = ForceMapping {
            invert_left: true,
            ..ForceMapping::default()
        };
        let FfEffect::Constant { direction, .. } = m.effect(ForceKind::Constant, &torque(0.0, 0.5)) else {
            unreachable!("a constant mapping gives a constant effect")
        };
        assert_eq!(direction, 0xC000);
    }

    #[test]
    fn rumble_follows_the_size_of_tau_and_buzzes_when_saturated() {
        let m = ForceMapping::default();
        assert_eq!(
            m.effect(ForceKind::Rumble, &torque(0.0, -0.5)),
            FfEffect::Rumble { strong: 32768, weak: 0 }
        );
        let sat = Torque {
            saturated: true,
            ..torque(0.6, 0.8)
        };
        assert_eq!(
            m.effect(ForceKind::Rumble, &sat),
            FfEffect::Rumble {
                strong: u16::MAX,
                weak: u16::MAX
            }
        );
        let faded = Torque { fade: 0.0, ..sat };
        assert!(m.effect(ForceKind::Rumble, &faded).is_zero());
    }

    #[test]
    fn modes_choose_by_capability() {
        assert_eq!(ForceMode::Auto.choose(true, true), Ok(Some(ForceKind::Constant)));
        assert_eq!(ForceMode::Auto.choose(false, true), Ok(Some(ForceKind::Rumble)));
        assert_eq!(ForceMode::Auto.choose(false, false), Ok(None));
        assert_eq!(ForceMode::Rumble.choose(true, true), Ok(Some(ForceKind::Rumble)));
        assert_eq!(ForceMode::Off.choose(true, true), Ok(None));
        assert!(
            ForceMode::Constant
                .choose(false, true)
                .unwrap_err()
                .contains("FF_CONSTANT")
        );
        assert!(ForceMode::Rumble.choose(true, false).is_err());
    }

    fn updater() -> ForceUpdater {
        ForceUpdater::new(ForceKind::Constant, ForceMapping::default(), UpdatePolicy::default())
    }

    fn at(t: Torque, at_s: f64) -> Rendered {
        Rendered { torque: t, at_s }
    }

    #[test]
    fn the_first_force_is_set_at_once_and_small_changes_are_not_resent() {
        let mut u = updater();
        assert_eq!(u.step(0.0, None), None, "nothing rendered, nothing playing");
        let r = at(torque(0.5, 0.0), 0.0);
        assert_eq!(u.step(0.0, Some(&r)), Some(FfCommand::Set(constant(&r.torque))));
        assert!(u.playing());
        // 0.5 % more: under the 256-count step.
        let r = at(torque(0.503, 0.0), 0.05);
        assert_eq!(u.step(0.05, Some(&r)), None);
        // 2 % more: sent.
        let r = at(torque(0.52, 0.0), 0.06);
        assert_eq!(u.step(0.06, Some(&r)), Some(FfCommand::Set(constant(&r.torque))));
        // Half a degree of turn is not sent; five degrees are.
        let r = at(
            torque(0.52 * 0.5f64.to_radians().cos(), 0.52 * 0.5f64.to_radians().sin()),
            0.08,
        );
        assert_eq!(u.step(0.08, Some(&r)), None);
        let r = at(
            torque(0.52 * 5f64.to_radians().cos(), 0.52 * 5f64.to_radians().sin()),
            0.09,
        );
        assert!(matches!(u.step(0.09, Some(&r)), Some(FfCommand::Set(_))));
    }

    #[test]
    fn updates_come_at_most_every_10_ms() {
        let mut u = updater();
        let mut sent = Vec::new();
        // A new, different τ_b every millisecond for a second.
        for i in 0..1000 {
            let t = f64::from(i) * 0.001;
            let r = at(torque(0.2 + 0.6 * (t * 7.0).sin().abs(), 0.3 * (t * 3.0).cos()), t);
            if let Some(FfCommand::Set(_)) = u.step(t, Some(&r)) {
                sent.push(t);
            }
        }
        assert!(sent.len() > 50, "a changing force is followed: {}", sent.len());
        assert!(sent.len() <= 100, "{} updates in 1 s", sent.len());
        for w in sent.windows(2) {
            assert!(w[1] - w[0] >= 0.010 - 1e-6, "{} then {}", w[0], w[1]);
        }
    }

    #[test]
    fn an_unchanged_force_is_refreshed_every_100_ms() {
        let mut u = updater();
        let mut sets = Vec::new();
        for i in 0..=50 {
            let t = f64::from(i) * 0.01;
            let r = at(torque(0.4, 0.1), t);
            if u.step(t, Some(&r)).is_some() {
                sets.push((t * 100.0).round() as i32);
            }
        }
        assert_eq!(sets, vec![0, 10, 20, 30, 40, 50]);
        assert!(UpdatePolicy::default().refresh_s * 1000.0 < f64::from(EFFECT_LENGTH_MS) / 2.0);
    }

    #[test]
    fn stale_feedback_stops_the_force_once_and_fresh_feedback_restarts_it() {
        let mut u = updater();
        let r = at(torque(0.5, 0.0), 0.0);
        assert!(u.step(0.0, Some(&r)).is_some());
        // The link's fade reaches 0: stop at once, whatever the rate limit.
        let stale = at(
            Torque {
                fade: 0.0,
                ..torque(0.5, 0.0)
            },
            0.001,
        );
        assert_eq!(u.step(0.001, Some(&stale)), Some(FfCommand::Stop));
        assert!(!u.playing());
        assert_eq!(u.step(0.02, Some(&stale)), None, "stopped once, not every tick");
        // Fading part way is still a force, weaker.
        let fading = at(
            Torque {
                fade: 0.5,
                ..torque(0.25, 0.0)
            },
            0.03,
        );
        assert!(matches!(u.step(0.03, Some(&fading)), Some(FfCommand::Set(_))));
    }

    #[test]
    fn release_and_a_silent_gpp_stop_the_force() {
        let mut u = updater();
        let r = at(torque(0.5, 0.0), 1.0);
        assert!(u.step(1.0, Some(&r)).is_some());
        assert_eq!(u.step(1.01, None), Some(FfCommand::Stop), "released");
        assert_eq!(u.step(1.02, None), None);
        assert!(u.step(1.03, Some(&at(torque(0.5, 0.0), 1.03))).is_some());
        // No rendering for longer than hold_s: the old torque is not trusted.
        assert!(
            matches!(u.step(1.2, Some(&at(torque(0.5, 0.0), 1.03))), Some(FfCommand::Set(_))),
            "within hold_s the last torque is refreshed"
        );
        let old = at(torque(0.5, 0.0), 1.03);
        assert_eq!(u.step(1.03 + 0.51, Some(&old)), Some(FfCommand::Stop));
    }

    #[test]
    fn a_lost_device_gets_the_force_afresh() {
        let mut u = updater();
        let r = at(torque(0.5, 0.0), 0.0);
        assert!(u.step(0.0, Some(&r)).is_some());
        u.lost();
        assert!(!u.playing());
        // No rate limit against commands to a device that is gone.
        assert_eq!(u.step(0.001, Some(&r)), Some(FfCommand::Set(constant(&r.torque))));
        // Changing kind counts as a change.
        let p = UpdatePolicy::default();
        assert!(p.differs(&constant(&r.torque), &FfEffect::Rumble { strong: 1, weak: 0 }));
        assert!(!p.differs(
            &FfEffect::Rumble { strong: 1000, weak: 0 },
            &FfEffect::Rumble { strong: 1100, weak: 0 }
        ));
    }

    #[test]
    fn angular_distance_wraps() {
        assert_eq!(angular_distance(0xFFF0, 0x0010), 0x20);
        assert_eq!(angular_distance(0x0000, 0x8000), 0x8000);
        assert_eq!(angular_distance(0x4000, 0x4000), 0);
    }
}

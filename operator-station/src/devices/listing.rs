//! What `operator-station devices` shows and how a device is picked by
//! name, pure: the glue in [`super::evdev`] gathers [`DeviceInfo`]s from
//! `/dev/input`, this formats them and chooses among them.

use std::fmt;
use std::path::PathBuf;

use super::DeviceError;

/// How a device was asked for: `evdev:PATH` or `evdev:NAME`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Selector {
    /// A device file or a link to one (`/dev/input/by-id/…-event-joystick`
    /// keeps its name across replugs, `/dev/input/eventN` may not).
    Path(PathBuf),
    /// A device name: exact, else a case-insensitive part of one.
    Name(String),
}

impl Selector {
    /// Anything with a `/` is a path; an `evdev:` prefix is allowed.
    pub fn parse(text: &str) -> Selector {
        let text = text.strip_prefix("evdev:").unwrap_or(text);
        if text.contains('/') {
            Selector::Path(PathBuf::from(text))
        } else {
            Selector::Name(text.to_owned())
        }
    }
}

impl fmt::Display for Selector {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Selector::Path(p) => write!(f, "{}", p.display()),
            Selector::Name(n) => write!(f, "{n}"),
        }
    }
}

/// Whether this user may open a device.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Access {
    /// Input and force output.
    ReadWrite,
    /// Input only: force output needs write access.
    ReadOnly,
    /// Not at all.
    Denied,
    /// Opening failed otherwise (the OS's words).
    Failed(String),
}

/// One absolute axis as the driver reports it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AxisInfo {
    /// `ABS_*` code.
    pub code: u16,
    /// Its name.
    pub name: String,
    /// Minimum count.
    pub min: i32,
    /// Maximum count.
    pub max: i32,
    /// The driver's dead band around the centre.
    pub flat: i32,
    /// The count now.
    pub value: i32,
}

/// Vendor and product, for `usb 046d:c215`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DeviceId {
    /// `BUS_*` number.
    pub bus: u16,
    /// USB vendor id.
    pub vendor: u16,
    /// USB product id.
    pub product: u16,
}

/// One `/dev/input/event*` device.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeviceInfo {
    /// The device file.
    pub path: PathBuf,
    /// Its name (from sysfs when the device itself cannot be opened).
    pub name: Option<String>,
    /// What this user may do with it.
    pub access: Access,
    /// Bus, vendor, product, when it could be opened.
    pub id: Option<DeviceId>,
    /// Absolute axes.
    pub axes: Vec<AxisInfo>,
    /// Buttons and keys: code and name.
    pub buttons: Vec<(u16, String)>,
    /// Force-feedback capabilities by name (`FF_CONSTANT`, `FF_RUMBLE` …).
    pub ff: Vec<String>,
    /// How many effects it holds at once.
    pub max_effects: usize,
}

/// The joystick buttons' range (`BTN_JOYSTICK` … ) and the gamepad's.
const JOYSTICK_BUTTONS: std::ops::RangeInclusive<u16> = 0x120..=0x12f;
const GAMEPAD_BUTTONS: std::ops::RangeInclusive<u16> = 0x130..=0x13e;

impl DeviceInfo {
    /// `joystick`, `gamepad`, or what else it is.
    pub fn kind(&self) -> &'static str {
        let has = |range: &std::ops::RangeInclusive<u16>| self.buttons.iter().any(|(c, _)| range.contains(c));
        match (has(&JOYSTICK_BUTTONS), has(&GAMEPAD_BUTTONS), self.axes.is_empty()) {
            _ if self.access == Access::Denied || matches!(self.access, Access::Failed(_)) => "unknown kind",
            (true, _, _) => "joystick",
            (false, true, _) => "gamepad",
            (false, false, false) => "other device with axes",
            (false, false, true) => "not a joystick",
        }
    }

    /// What τ_b would become on it.
    pub fn force_output(&self) -> &'static str {
        let has = |name: &str| self.ff.iter().any(|f| f == name);
        if has("FF_CONSTANT") {
            "constant force (τ_b with its direction)"
        } else if has("FF_RUMBLE") {
            "rumble only (strength follows |τ_b|)"
        } else {
            "none"
        }
    }
}

impl fmt::Display for DeviceInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = self.name.as_deref().unwrap_or("(no name)");
        write!(f, "{}: \"{name}\"", self.path.display())?;
        if let Some(id) = self.id {
            let bus = match id.bus {
                0x03 => "usb".to_owned(),
                0x05 => "bluetooth".to_owned(),
                0x06 => "virtual".to_owned(),
                other => format!("bus {other:#04x}"),
            };
            write!(f, " ({bus} {:04x}:{:04x})", id.vendor, id.product)?;
        }
        match &self.access {
            Access::Denied => {
                return writeln!(
                    f,
                    "\n  permission denied: this user cannot open it (install deploy/99-teleop-joystick.rules, \
                     see README \"Devices\", or join the `input` group)"
                );
            }
            Access::Failed(why) => return writeln!(f, "\n  cannot open it: {why}"),
            Access::ReadWrite => writeln!(f, ", {}, read/write", self.kind())?,
            Access::ReadOnly => writeln!(
                f,
                ", {}, read-only (input works; force output needs write access: install the udev rule)",
                self.kind()
            )?,
        }
        if self.axes.is_empty() {
            writeln!(f, "  axes: none")?;
        } else {
            let axes: Vec<String> = self
                .axes
                .iter()
                .map(|a| format!("{} {}…{} flat {} (now {})", a.name, a.min, a.max, a.flat, a.value))
                .collect();
            writeln!(f, "  axes: {}", axes.join(", "))?;
        }
        let names: Vec<&str> = self.buttons.iter().map(|(_, n)| n.as_str()).collect();
        if names.is_empty() {
            writeln!(f, "  buttons: none")?;
        } else if names.len() > 24 {
            writeln!(f, "  buttons ({}): {} …", names.len(), names[..24].join(" "))?;
        } else {
            writeln!(f, "  buttons ({}): {}", names.len(), names.join(" "))?;
        }
        if self.ff.is_empty() {
            writeln!(f, "  force feedback: none")?;
        } else {
            writeln!(
                f,
                "  force feedback: {} ({} effects at once) → τ_b as {}",
                self.ff.join(" "),
                self.max_effects,
                self.force_output()
            )?;
        }
        Ok(())
    }
}

/// What `devices` says when `/dev/input` holds no event device.
pub fn no_devices_message(dir_exists: bool) -> String {
    let why = if dir_exists {
        "/dev/input has no event devices"
    } else {
        "there is no /dev/input on this machine (a container or VM without input devices?)"
    };
    format!(
        "no input devices found: {why}.\n\
         Check: plug the joystick in, then `ls -l /dev/input` should show eventN files \
         (and `ls -l /dev/input/by-id` a link ending in -event-joystick).\n\
         If they exist but are not listed here, this user cannot read them: install \
         deploy/99-teleop-joystick.rules (see README \"Devices\")."
    )
}

/// A device as [`select`] sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Candidate {
    /// The device file.
    pub path: PathBuf,
    /// Its name, if known.
    pub name: Option<String>,
    /// This user cannot open it.
    pub denied: bool,
}

/// The one device whose name is `wanted`, else the one whose name contains
/// it ignoring case; several matches are an error listing them, and a match
/// this user cannot open is a permission error on it.
pub fn select(candidates: &[Candidate], wanted: &str) -> Result<PathBuf, DeviceError> {
    let exact: Vec<&Candidate> = candidates
        .iter()
        .filter(|c| c.name.as_deref() == Some(wanted))
        .collect();
    let lower = wanted.to_lowercase();
    let matches = if exact.is_empty() {
        candidates
            .iter()
            .filter(|c| c.name.as_deref().is_some_and(|n| n.to_lowercase().contains(&lower)))
            .collect()
    } else {
        exact
    };
    match matches[..] {
        [] => Err(DeviceError::NotFound(wanted.to_owned())),
        [one] if one.denied => Err(DeviceError::PermissionDenied { path: one.path.clone() }),
        [one] => Ok(one.path.clone()),
        _ => Err(DeviceError::Ambiguous {
            selector: wanted.to_owned(),
            candidates: matches
                .iter()
                .map(|c| format!("{} \"{}\"", c.path.display(), c.name.as_deref().unwrap_or("")))
                .collect(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(path: &str, name: &str, denied: bool) -> Candidate {
        Candidate {
            path: path.into(),
            name: Some(name.into()),
            denied,
        }
    }

    fn devices() -> Vec<Candidate> {
        vec![
            cand("/dev/input/event0", "AT Translated Set 2 keyboard", false),
            cand("/dev/input/event5", "Logitech Extreme 3D", false),
            cand("/dev/input/event6", "Microsoft X-Box 360 pad", false),
            cand("/dev/input/event7", "Microsoft X-Box 360 pad 2", true),
            Candidate {
                path: "/dev/input/event9".into(),
                name: None,
                denied: true,
            },
        ]
    }

    #[test]
    fn selectors_with_a_slash_are_paths() {
        assert_eq!(
            Selector::parse("evdev:/dev/input/event3"),
            Selector::Path("/dev/input/event3".into())
        );
        assert_eq!(Selector::parse("Extreme 3D"), Selector::Name("Extreme 3D".into()));
        assert_eq!(Selector::parse("evdev:pad").to_string(), "pad");
    }

    #[test]
    fn exact_names_win_then_case_insensitive_parts() {
        let d = devices();
        assert_eq!(
            select(&d, "Logitech Extreme 3D").unwrap(),
            PathBuf::from("/dev/input/event5")
        );
        assert_eq!(select(&d, "extreme").unwrap(), PathBuf::from("/dev/input/event5"));
        // Exact beats a longer name that contains it.
        assert_eq!(
            select(&d, "Microsoft X-Box 360 pad").unwrap(),
            PathBuf::from("/dev/input/event6")
        );
    }

    #[test]
    fn ambiguity_lists_every_candidate() {
        let e = select(&devices(), "x-box").unwrap_err();
        let text = e.to_string();
        assert!(matches!(e, DeviceError::Ambiguous { ref candidates, .. } if candidates.len() == 2));
        assert!(
            text.contains("/dev/input/event6") && text.contains("/dev/input/event7"),
            "{text}"
        );
        assert!(text.contains("by-id"), "{text}");
    }

    #[test]
    fn a_match_that_cannot_be_opened_is_a_permission_error_and_none_is_not_found() {
        let e = select(&devices(), "pad 2").unwrap_err();
        assert!(matches!(e, DeviceError::PermissionDenied { ref path } if path.ends_with("event7")));
        assert!(e.to_string().contains("99-teleop-joystick.rules"), "{e}");
        let e = select(&devices(), "wheel").unwrap_err().to_string();
        assert!(e.contains("`wheel`") && e.contains("operator-station devices"), "{e}");
    }

    fn info() -> DeviceInfo {
        DeviceInfo {
            path: "/dev/input/event5".into(),
            name: Some("Logitech Extreme 3D".into()),
            access: Access::ReadWrite,
            id: Some(DeviceId {
                bus: 3,
                vendor: 0x046d,
                product: 0xc215,
            }),
            axes: vec![AxisInfo {
                code: 1,
                name: "ABS_Y".into(),
                min: 0,
                max: 1023,
                flat: 63,
                value: 512,
            }],
            buttons: vec![(0x120, "BTN_TRIGGER".into()), (0x121, "BTN_THUMB".into())],
            ff: vec!["FF_CONSTANT".into(), "FF_RUMBLE".into(), "FF_GAIN".into()],
            max_effects: 16,
        }
    }

    #[test]
    fn a_listing_shows_axes_buttons_force_and_access() {
        let text = info().to_string();
        for part in [
            "/dev/input/event5: \"Logitech Extreme 3D\" (usb 046d:c215), joystick, read/write",
            "ABS_Y 0…1023 flat 63 (now 512)",
            "buttons (2): BTN_TRIGGER BTN_THUMB",
            "FF_CONSTANT FF_RUMBLE FF_GAIN (16 effects at once) → τ_b as constant force",
        ] {
            assert!(text.contains(part), "missing {part:?} in\n{text}");
        }
        let rumble = DeviceInfo {
            ff: vec!["FF_RUMBLE".into()],
            buttons: vec![(0x130, "BTN_SOUTH".into())],
            access: Access::ReadOnly,
            ..info()
        };
        let text = rumble.to_string();
        assert!(
            text.contains("gamepad, read-only") && text.contains("rumble only"),
            "{text}"
        );
        let denied = DeviceInfo {
            access: Access::Denied,
            id: None,
            axes: vec![],
            buttons: vec![],
            ff: vec![],
            ..info()
        };
        let text = denied.to_string();
        assert!(
            text.contains("permission denied") && text.contains("99-teleop-joystick.rules"),
            "{text}"
        );
        assert!(
            !text.contains("axes"),
            "nothing is known of a device not opened: {text}"
        );
    }

    #[test]
    fn the_no_devices_message_says_how_to_check() {
        let m = no_devices_message(false);
        assert!(m.contains("no /dev/input") && m.contains("ls -l /dev/input"), "{m}");
        let m = no_devices_message(true);
        assert!(
            m.contains("no event devices") && m.contains("99-teleop-joystick.rules"),
            "{m}"
        );
    }
}

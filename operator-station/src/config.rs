//! `operator-station drive` configuration: a TOML file whose every field is
//! also a flag (flags win); see `deploy/operator.toml`.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use teleop_protocol::netem::{LinkImpairment, NetemSpec};

use crate::delay::DelayShaping;
use crate::devices::DeviceConfigs;
use crate::devices::joystick::JoystickConfig;
use crate::devices::serial::SerialJoystickConfig;
use crate::drive::Dial;
use crate::haptics::Saturation;
use crate::link::HapticConfig;

/// The file as written; every field optional.
#[derive(Debug, Clone, Default, Deserialize, clap::Args)]
#[serde(deny_unknown_fields)]
pub struct DriveConfig {
    /// Dial the robot daemon at this address.
    #[arg(long)]
    pub connect: Option<SocketAddr>,
    /// Wait for a robot daemon started with `serve --dial` to call this address.
    #[arg(long)]
    pub listen: Option<SocketAddr>,
    /// Directory with ca.pem and this operator's NAME.pem / NAME.key [default: certs].
    #[arg(long)]
    pub certs: Option<PathBuf>,
    /// Our certificate name in the certificate directory [default: operator].
    #[arg(long)]
    pub name: Option<String>,
    /// The robot's certificate name [default: robot].
    #[arg(long)]
    pub robot_name: Option<String>,
    /// Stick source: `keyboard`, `evdev:NAME_OR_PATH` (a joystick or
    /// gamepad, see `operator-station devices`), `serial:PORT` (the seed's
    /// serial haptic joystick), `script:FILE.csv`,
    /// `route:SCENARIO.toml` or `model:careful|steady|hasty:SCENARIO.toml`
    /// [default: keyboard].
    #[arg(long)]
    pub input: Option<String>,
    /// Join as an observer: feedback only, no commands.
    #[arg(long, num_args = 0..=1, default_missing_value = "true")]
    pub observe: Option<bool>,
    /// Delay-aware shaping: cap the commanded speed at 0.1 m per measured
    /// round trip and scale K_b down above 150 ms (see the README) [default: false].
    #[arg(long, num_args = 0..=1, default_missing_value = "true")]
    pub delay_shaping: Option<bool>,
    /// End the session after this many seconds.
    #[arg(long)]
    pub time_limit_s: Option<f64>,
    /// K_b of eq 4: torque (full scale 1) per newton of F_b [default: 0.05].
    #[arg(long)]
    pub k_b: Option<f64>,
    /// Eq 5's saturation: `preserve-direction` or `per-axis` [default: preserve-direction].
    #[arg(long)]
    pub saturation: Option<String>,
    /// Feedback older than this starts fading the force (ms) [default: 150].
    #[arg(long)]
    pub stale_after_ms: Option<u64>,
    /// The fade's length (ms) [default: 250].
    #[arg(long)]
    pub fade_ms: Option<u64>,
    /// Impair what this station sends (operator → robot) in this process,
    /// beneath QUIC: a netem spec such as `delay 40ms 5ms loss 1%`. For
    /// tests and experiments; off by default.
    #[arg(long, value_name = "SPEC")]
    pub netem_up: Option<String>,
    /// Impair what reaches this station (robot → operator); the same syntax as `--netem-up`.
    #[arg(long, value_name = "SPEC")]
    pub netem_down: Option<String>,
    /// Seed of the impairment's randomness [default: 1].
    #[arg(long)]
    pub netem_seed: Option<u64>,
    /// Record the session to this MCAP file (replaced if it exists): see
    /// `operator_station::record` for the topics [default: none].
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// The `[joystick]` table: axis map, calibration, deadman and force
    /// output of an `evdev:` input. File only, no flag.
    #[arg(skip)]
    #[serde(default)]
    pub joystick: Option<JoystickConfig>,
    /// The `[serial_joystick]` table: port speed, calibration and PWM
    /// limits of a `serial:` input (the seed's haptic joystick). File only.
    #[arg(skip)]
    #[serde(default)]
    pub serial_joystick: Option<SerialJoystickConfig>,
}

/// A configuration that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum DriveConfigError {
    /// The file cannot be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// Not valid TOML for this struct.
    #[error("{path}: {source}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// Where and what.
        source: toml::de::Error,
    },
    /// A value is not allowed.
    #[error("`{field}`: {why}")]
    Invalid {
        /// The field or flag.
        field: &'static str,
        /// What to do.
        why: String,
    },
}

/// A valid configuration.
#[derive(Debug, Clone)]
pub struct DriveSettings {
    /// Who dials whom.
    pub dial: Dial,
    /// Certificate directory.
    pub certs: PathBuf,
    /// Our certificate name.
    pub name: String,
    /// The `--input` value.
    pub input: String,
    /// Observer instead of controller.
    pub observe: bool,
    /// Session time limit (s).
    pub time_limit_s: Option<f64>,
    /// Force rendering.
    pub haptics: HapticConfig,
    /// The link impairment beneath QUIC, from this side (none by default).
    pub impairment: LinkImpairment,
    /// The delay-aware remedy, if on.
    pub delay_shaping: Option<DelayShaping>,
    /// Joystick axes, deadman and force output (`evdev:` inputs), and the
    /// serial joystick's settings (`serial:` inputs).
    pub devices: DeviceConfigs,
    /// Where to record the session, if anywhere.
    pub record: Option<PathBuf>,
}

impl DriveConfig {
    /// Reads a file.
    pub fn load(path: &Path) -> Result<DriveConfig, DriveConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| DriveConfigError::Read {
            path: path.into(),
            source,
        })?;
        toml::from_str(&text).map_err(|source| DriveConfigError::Parse {
            path: path.into(),
            source,
        })
    }

    /// This configuration with every field `flags` sets replaced.
    pub fn overridden_by(self, flags: DriveConfig) -> DriveConfig {
        DriveConfig {
            connect: flags.connect.or(self.connect),
            listen: flags.listen.or(self.listen),
            certs: flags.certs.or(self.certs),
            name: flags.name.or(self.name),
            robot_name: flags.robot_name.or(self.robot_name),
            input: flags.input.or(self.input),
            observe: flags.observe.or(self.observe),
            delay_shaping: flags.delay_shaping.or(self.delay_shaping),
            time_limit_s: flags.time_limit_s.or(self.time_limit_s),
            k_b: flags.k_b.or(self.k_b),
            saturation: flags.saturation.or(self.saturation),
            stale_after_ms: flags.stale_after_ms.or(self.stale_after_ms),
            fade_ms: flags.fade_ms.or(self.fade_ms),
            netem_up: flags.netem_up.or(self.netem_up),
            netem_down: flags.netem_down.or(self.netem_down),
            netem_seed: flags.netem_seed.or(self.netem_seed),
            record: flags.record.or(self.record),
            joystick: flags.joystick.or(self.joystick),
            serial_joystick: flags.serial_joystick.or(self.serial_joystick),
        }
    }

    /// Checks everything and fills in the defaults.
    pub fn settle(self) -> Result<DriveSettings, DriveConfigError> {
        let invalid = |field, why: &str| DriveConfigError::Invalid {
            field,
            why: why.to_owned(),
        };
        let dial = match (self.connect, self.listen) {
            (Some(addr), None) => Dial::Connect {
                addr,
                server_name: self.robot_name.unwrap_or_else(|| "robot".into()),
            },
            (None, Some(addr)) => Dial::Listen { addr },
            (Some(_), Some(_)) => return Err(invalid("connect", "give `connect` or `listen`, not both")),
            (None, None) => {
                return Err(invalid(
                    "connect",
                    "give --connect ADDR (dial the robot) or --listen ADDR (the robot dials us)",
                ));
            }
        };
        let defaults = HapticConfig::default();
        let k_b = self.k_b.unwrap_or(defaults.k_b);
        if !(k_b.is_finite() && k_b >= 0.0) {
            return Err(invalid("k_b", "must be a finite, non-negative gain"));
        }
        let saturation = match self.saturation.as_deref() {
            None | Some("preserve-direction") => Saturation::PreserveDirection,
            Some("per-axis") => Saturation::PerAxis,
            Some(_) => return Err(invalid("saturation", "choose `preserve-direction` or `per-axis`")),
        };
        if let Some(t) = self.time_limit_s
            && !(t.is_finite() && t > 0.0)
        {
            return Err(invalid("time_limit_s", "must be a positive number of seconds"));
        }
        let netem = |field, text: &Option<String>| {
            NetemSpec::load_optional(text.as_deref()).map_err(|e| invalid(field, &e.to_string()))
        };
        let impairment = LinkImpairment::operator(
            netem("netem_up", &self.netem_up)?,
            netem("netem_down", &self.netem_down)?,
            self.netem_seed.unwrap_or(LinkImpairment::DEFAULT_SEED),
        );
        let joystick = self.joystick.unwrap_or_default();
        crate::devices::evdev::check_config(&joystick).map_err(|e| invalid("joystick", &e.to_string()))?;
        let serial = self.serial_joystick.unwrap_or_default();
        serial
            .validate()
            .map_err(|e| invalid("serial_joystick", &e.to_string()))?;
        let ms = |v: Option<u64>, default: f64| v.map_or(default, |ms| ms as f64 / 1000.0);
        Ok(DriveSettings {
            dial,
            certs: self.certs.unwrap_or_else(|| "certs".into()),
            name: self.name.unwrap_or_else(|| "operator".into()),
            input: self.input.unwrap_or_else(|| "keyboard".into()),
            observe: self.observe.unwrap_or(false),
            time_limit_s: self.time_limit_s,
            haptics: HapticConfig {
                k_b,
                saturation,
                stale_after_s: ms(self.stale_after_ms, defaults.stale_after_s),
                fade_s: ms(self.fade_ms, defaults.fade_s),
                ..defaults
            },
            impairment,
            delay_shaping: self.delay_shaping.unwrap_or(false).then(DelayShaping::default),
            devices: DeviceConfigs { joystick, serial },
            record: self.record,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_override_the_file_and_dial_is_required() {
        let file: DriveConfig = toml::from_str("connect = \"10.0.0.2:4433\"\nk_b = 0.1\nfade_ms = 400\n").unwrap();
        let flags = DriveConfig {
            k_b: Some(0.02),
            ..DriveConfig::default()
        };
        let s = file.overridden_by(flags).settle().unwrap();
        assert_eq!(s.haptics.k_b, 0.02);
        assert_eq!(s.haptics.fade_s, 0.4);
        assert!(matches!(s.dial, Dial::Connect { ref server_name, .. } if server_name == "robot"));
        let e = DriveConfig::default().settle().unwrap_err().to_string();
        assert!(e.contains("--connect"), "{e}");
        let e = DriveConfig {
            listen: Some("0.0.0.0:4433".parse().unwrap()),
            saturation: Some("round".into()),
            ..DriveConfig::default()
        }
        .settle()
        .unwrap_err()
        .to_string();
        assert!(e.contains("saturation"), "{e}");
        assert!(toml::from_str::<DriveConfig>("conect = \"1.2.3.4:5\"").is_err());
    }

    #[test]
    fn the_joystick_table_is_checked_when_settled() {
        let file: DriveConfig = toml::from_str(
            "connect = \"10.0.0.2:4433\"\n[joystick]\ndeadman = \"BTN_TL\"\nforce = \"off\"\n\
             [joystick.forward]\naxis = \"ABS_RY\"\ninvert = true\n",
        )
        .unwrap();
        let s = file.settle().unwrap();
        assert_eq!(s.devices.joystick.deadman.as_deref(), Some("BTN_TL"));
        assert_eq!(s.devices.joystick.forward.axis, "ABS_RY");
        assert_eq!(
            s.devices.joystick.left.axis, "ABS_X",
            "the untouched axis keeps its default"
        );
        let plain: DriveConfig = toml::from_str("connect = \"10.0.0.2:4433\"\n").unwrap();
        assert_eq!(plain.settle().unwrap().devices.joystick, JoystickConfig::default());
        for (table, needle) in [
            ("[joystick]\ndeadman = \"BTN_TRIGER\"\n", "BTN_TRIGER"),
            ("[joystick]\nforce_gain = 1.5\n", "force_gain"),
            (
                "[joystick.left]\naxis = \"ABS_X\"\nmin = 10\nmax = 5\ninvert = true\n",
                "min < centre < max",
            ),
        ] {
            let text = format!("connect = \"10.0.0.2:4433\"\n{table}");
            let e = toml::from_str::<DriveConfig>(&text)
                .unwrap()
                .settle()
                .unwrap_err()
                .to_string();
            assert!(e.contains("joystick") && e.contains(needle), "{e}");
        }
        assert!(toml::from_str::<DriveConfig>("[joystick]\nforce = \"strong\"\n").is_err());
    }

    #[test]
    fn the_operator_sends_up_and_receives_down_and_no_impairment_is_the_default() {
        let file: DriveConfig = toml::from_str("connect = \"10.0.0.2:4433\"\nnetem_up = \"delay 10ms\"\n").unwrap();
        assert!(file.clone().settle().unwrap().impairment.ingress.is_none());
        let flags = DriveConfig {
            netem_down: Some("delay 30ms".into()),
            netem_seed: Some(4),
            ..DriveConfig::default()
        };
        let i = file.overridden_by(flags).settle().unwrap().impairment;
        assert_eq!(i.egress, "delay 10ms".parse().unwrap());
        assert_eq!(i.ingress, "delay 30ms".parse().unwrap());
        assert_eq!(i.seed, 4);
        let plain: DriveConfig = toml::from_str("connect = \"10.0.0.2:4433\"\n").unwrap();
        assert!(plain.settle().unwrap().impairment.is_none());
    }
}

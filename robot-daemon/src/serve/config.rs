//! `robot-daemon serve` configuration: a TOML file whose every field is also
//! a command-line flag (flags win), parsed once into a [`ServeSettings`]
//! that cannot be wrong.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use sim_robot::can_base::CanBaseConfig;
use sim_robot::scenario::{Scenario, ScenarioError};
use teleop_protocol::netem::{LinkImpairment, NetemSpec};

use crate::can::{CanBackendConfig, HeadingSource, ModuleLimits, OdometryConfig};
use crate::core::avoidance;
use crate::core::profile::Profile;
use crate::core::sonar::SonarLayout;

/// The configuration file, as written. Every field is optional; see
/// `deploy/robot.toml` for a commented example.
#[derive(Debug, Clone, Default, Deserialize, clap::Args)]
#[serde(deny_unknown_fields)]
pub struct ServeConfig {
    /// The robot's name: its certificate is `NAME.pem` in the certificate
    /// directory, and operators dial it by this name [default: robot].
    #[arg(long)]
    pub robot_name: Option<String>,
    /// UDP address to accept operator stations on [default: 0.0.0.0:4433,
    /// or none with --dial].
    #[arg(long)]
    pub listen: Option<SocketAddr>,
    /// Dial a listening operator station at this address instead of (or as
    /// well as) listening: for robots behind NAT or on mobile networks.
    #[arg(long)]
    pub dial: Option<SocketAddr>,
    /// The certificate name of the operator station to dial [default: operator].
    #[arg(long)]
    pub dial_name: Option<String>,
    /// Directory made by `robot-daemon certs init` [default: certs].
    #[arg(long)]
    pub certs: Option<PathBuf>,
    /// The base: `sim` (the simulator), `can` (the CAN base on
    /// `can_interface`) or `sim-can` (the simulated CAN base: the whole CAN
    /// path in-process) [default: sim].
    #[arg(long)]
    pub backend: Option<String>,
    /// SocketCAN interface of the base with `backend = "can"` [default: can0].
    #[arg(long)]
    pub can_interface: Option<String>,
    /// Encoder ticks per metre of wheel travel, `can` and `sim-can`
    /// [default: 20000, the simulated base's].
    #[arg(long)]
    pub can_ticks_per_m: Option<f64>,
    /// Distance between the wheels (m), `can` only: `sim-can` takes the
    /// scenario's [default: 0.35, the seed's base].
    #[arg(long)]
    pub can_wheel_base_m: Option<f64>,
    /// Where the odometry's turn comes from: `gyro` (while it is fresh,
    /// the encoders otherwise) or `encoders` [default: gyro].
    #[arg(long)]
    pub can_heading: Option<String>,
    /// Fraction of the compass-minus-odometry heading applied per compass
    /// sample, in [0, 1]; only right where the odometry's x axis points east
    /// [default: 0, compass ignored].
    #[arg(long)]
    pub can_compass_gain: Option<f64>,
    /// The sonar module's scan period (ms): the sonar counts as silent after
    /// three; `sim-can` scans at it [default: the profile's DAP period].
    #[arg(long)]
    pub can_scan_period_ms: Option<u64>,
    /// Scenario the simulator runs [default: the built-in cluttered room].
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Simulator noise seed [default: the scenario's].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Loop periods, gains and limits: `default` or `paper` [default: default].
    #[arg(long)]
    pub profile: Option<String>,
    /// Avoidance method [default: collision-vector].
    #[arg(long)]
    pub method: Option<String>,
    /// `false` turns autonomous avoidance off: the obstacle force still goes
    /// to the operator but no longer pushes the robot, and the approach
    /// guard is off. For experiments (the seed's Fig. 18) with the simulator
    /// only; refused with any other backend [default: true].
    #[arg(long)]
    pub autonomous_avoidance: Option<bool>,
    /// No valid command for this long stops the robot (ms) [default: three
    /// GPP periods, 150 ms in the default profile].
    #[arg(long)]
    pub command_timeout_ms: Option<u64>,
    /// A sonar scan older than this stops the robot (ms) [default: five DAP periods].
    #[arg(long)]
    pub sonar_timeout_ms: Option<u64>,
    /// Feedback datagrams per second to every session [default: 50].
    #[arg(long)]
    pub feedback_hz: Option<f64>,
    /// Deceleration of safety stops (m/s²) [default: the profile's max_accel].
    #[arg(long)]
    pub brake_decel: Option<f64>,
    /// Top speed (m/s), overriding the profile's.
    #[arg(long)]
    pub max_speed: Option<f64>,
    /// Top turn rate (rad/s), overriding the profile's.
    #[arg(long)]
    pub max_turn_rate: Option<f64>,
    /// Largest change of speed per second (m/s²), overriding the profile's.
    #[arg(long)]
    pub max_accel: Option<f64>,
    /// Largest change of turn rate per second (rad/s²), overriding the profile's.
    #[arg(long)]
    pub max_turn_accel: Option<f64>,
    /// Top speed of either wheel (m/s), overriding the profile's.
    #[arg(long)]
    pub max_wheel_speed: Option<f64>,
    /// Impair what arrives from operators (operator → robot) in this
    /// process, beneath QUIC: a netem spec such as `delay 40ms 5ms loss 1%`.
    /// For tests and experiments; off by default.
    #[arg(long, value_name = "SPEC")]
    pub netem_up: Option<String>,
    /// Impair what this robot sends (robot → operator); the same syntax as `--netem-up`.
    #[arg(long, value_name = "SPEC")]
    pub netem_down: Option<String>,
    /// Seed of the impairment's randomness [default: 1].
    #[arg(long)]
    pub netem_seed: Option<u64>,
    /// Frames per second of the simulated forward camera, sent to every
    /// session on its view stream; 0 turns it off (the scene is still
    /// sent). Simulated backends only [default: 5].
    #[arg(long)]
    pub camera_hz: Option<f64>,
    /// How old a camera frame is when it leaves (s): the video pipeline's
    /// latency, on top of the network's [default: 0.2].
    #[arg(long)]
    pub camera_latency_s: Option<f64>,
    /// The camera's full horizontal field of view (degrees) [default: 60].
    #[arg(long)]
    pub camera_fov_deg: Option<f64>,
    /// Record the session to this MCAP file (replaced if it exists):
    /// commands, feedback, the DAP's internals, pose, sonar, link state.
    /// A full disk stops the recording, never the robot [default: none].
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
}

/// The built-in scenario of `serve` and the demo.
pub const BUILTIN_SCENARIO: &str = include_str!("../../../sim-robot/scenarios/cluttered-room.toml");

/// The configuration cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The file is not valid TOML for this struct.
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
        /// The field (or flag) name.
        field: &'static str,
        /// What to do.
        why: String,
    },
    /// The scenario does not load.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
}

/// The base to drive.
#[derive(Debug, Clone)]
pub enum BackendChoice {
    /// The simulator running a scenario.
    Sim {
        /// The scenario.
        scenario: Box<Scenario>,
        /// Noise seed.
        seed: u64,
    },
    /// The CAN base on a SocketCAN interface.
    Can {
        /// The interface, e.g. `can0`.
        interface: String,
        /// What the backend needs to know about the base.
        config: Box<CanBackendConfig>,
    },
    /// The simulated CAN base of a scenario, in-process.
    SimCan {
        /// The scenario.
        scenario: Box<Scenario>,
        /// Noise seed.
        seed: u64,
        /// The simulated base's modules.
        base: Box<CanBaseConfig>,
        /// The odometry's choices (ticks and wheel base follow the base
        /// and the scenario).
        odometry: OdometryConfig,
    },
}

impl BackendChoice {
    /// Whether nothing real moves: experiment settings are refused otherwise.
    pub fn is_simulated(&self) -> bool {
        match self {
            BackendChoice::Sim { .. } | BackendChoice::SimCan { .. } => true,
            BackendChoice::Can { .. } => false,
        }
    }

    /// The scenario a simulator runs; `None` for the real base.
    pub fn scenario(&self) -> Option<&Scenario> {
        match self {
            BackendChoice::Sim { scenario, .. } | BackendChoice::SimCan { scenario, .. } => Some(scenario),
            BackendChoice::Can { .. } => None,
        }
    }
}

/// A valid configuration.
#[derive(Debug, Clone)]
pub struct ServeSettings {
    /// The robot's name.
    pub robot_name: String,
    /// Where to listen, if at all.
    pub listen: Option<SocketAddr>,
    /// Whom to dial, if anyone: address and certificate name.
    pub dial: Option<(SocketAddr, String)>,
    /// Certificate directory.
    pub certs: PathBuf,
    /// The base.
    pub backend: BackendChoice,
    /// Periods, gains, limits (with overrides applied).
    pub profile: Profile,
    /// Avoidance method.
    pub method: String,
    /// Whether obstacles push the robot (see the flag).
    pub autonomous_avoidance: bool,
    /// Watchdog timeout (s).
    pub command_timeout_s: f64,
    /// Sonar staleness limit (s).
    pub sonar_timeout_s: f64,
    /// Feedback period (s).
    pub feedback_period_s: f64,
    /// Safety-stop deceleration (m/s²).
    pub brake_decel_mps2: f64,
    /// The link impairment beneath QUIC, from this side (none by default).
    pub impairment: LinkImpairment,
    /// The simulated forward camera; `None` when it is off or the base is real.
    pub camera: Option<CameraSettings>,
    /// Where to record the session, if anywhere.
    pub record: Option<PathBuf>,
}

/// The simulated forward camera, checked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraSettings {
    /// Time between frames (s).
    pub period_s: f64,
    /// How old a frame is when it leaves (s).
    pub latency_s: f64,
    /// Full horizontal field of view (rad).
    pub fov_rad: f64,
}

/// Most camera frames per second: more would be video, which this link
/// does not carry.
pub const MAX_CAMERA_HZ: f64 = 30.0;
/// Longest camera latency (s): the frames in flight are kept in memory.
pub const MAX_CAMERA_LATENCY_S: f64 = 5.0;

impl ServeConfig {
    /// Reads a file.
    pub fn load(path: &Path) -> Result<ServeConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.into(),
            source,
        })?;
        toml::from_str(&text).map_err(|source| ConfigError::Parse {
            path: path.into(),
            source,
        })
    }

    /// This configuration with every field `flags` sets replaced.
    pub fn overridden_by(self, flags: ServeConfig) -> ServeConfig {
        ServeConfig {
            robot_name: flags.robot_name.or(self.robot_name),
            listen: flags.listen.or(self.listen),
            dial: flags.dial.or(self.dial),
            dial_name: flags.dial_name.or(self.dial_name),
            certs: flags.certs.or(self.certs),
            backend: flags.backend.or(self.backend),
            can_interface: flags.can_interface.or(self.can_interface),
            can_ticks_per_m: flags.can_ticks_per_m.or(self.can_ticks_per_m),
            can_wheel_base_m: flags.can_wheel_base_m.or(self.can_wheel_base_m),
            can_heading: flags.can_heading.or(self.can_heading),
            can_compass_gain: flags.can_compass_gain.or(self.can_compass_gain),
            can_scan_period_ms: flags.can_scan_period_ms.or(self.can_scan_period_ms),
            scenario: flags.scenario.or(self.scenario),
            seed: flags.seed.or(self.seed),
            profile: flags.profile.or(self.profile),
            method: flags.method.or(self.method),
            autonomous_avoidance: flags.autonomous_avoidance.or(self.autonomous_avoidance),
            command_timeout_ms: flags.command_timeout_ms.or(self.command_timeout_ms),
            sonar_timeout_ms: flags.sonar_timeout_ms.or(self.sonar_timeout_ms),
            feedback_hz: flags.feedback_hz.or(self.feedback_hz),
            brake_decel: flags.brake_decel.or(self.brake_decel),
            max_speed: flags.max_speed.or(self.max_speed),
            max_turn_rate: flags.max_turn_rate.or(self.max_turn_rate),
            max_accel: flags.max_accel.or(self.max_accel),
            max_turn_accel: flags.max_turn_accel.or(self.max_turn_accel),
            max_wheel_speed: flags.max_wheel_speed.or(self.max_wheel_speed),
            netem_up: flags.netem_up.or(self.netem_up),
            netem_down: flags.netem_down.or(self.netem_down),
            netem_seed: flags.netem_seed.or(self.netem_seed),
            camera_hz: flags.camera_hz.or(self.camera_hz),
            camera_latency_s: flags.camera_latency_s.or(self.camera_latency_s),
            camera_fov_deg: flags.camera_fov_deg.or(self.camera_fov_deg),
            record: flags.record.or(self.record),
        }
    }

    /// Checks everything and fills in the defaults.
    pub fn settle(self) -> Result<ServeSettings, ConfigError> {
        let invalid = |field, why: String| ConfigError::Invalid { field, why };
        let mut profile = Profile::by_name(self.profile.as_deref().unwrap_or("default"))
            .map_err(|e| invalid("profile", e.to_string()))?;
        if let Some(v) = self.max_speed {
            profile.limits.max_speed_mps = v;
        }
        let l = &mut profile.limits;
        for (slot, value) in [
            (&mut l.max_turn_rate_rps, self.max_turn_rate),
            (&mut l.max_accel_mps2, self.max_accel),
            (&mut l.max_turn_accel_rps2, self.max_turn_accel),
            (&mut l.max_wheel_speed_mps, self.max_wheel_speed),
        ] {
            if let Some(v) = value {
                *slot = v;
            }
        }
        profile
            .limits
            .validate()
            .map_err(|e| invalid("limits", e.to_string()))?;
        let can = CanOptions::settle(&self, self.backend.as_deref().unwrap_or("sim"), profile.dap_period_s)?;
        let method = self.method.unwrap_or_else(|| "collision-vector".into());
        avoidance::by_name(&method).map_err(|e| invalid("method", e.to_string()))?;

        let command_timeout_s = match self.command_timeout_ms {
            Some(ms) => ms as f64 / 1000.0,
            None => 3.0 * profile.gpp_period_s,
        };
        if command_timeout_s < 2.0 * profile.gpp_period_s {
            return Err(invalid(
                "command_timeout_ms",
                format!(
                    "{:.0} ms is under two GPP periods ({:.0} ms): every jittered command would stop the robot",
                    command_timeout_s * 1e3,
                    2e3 * profile.gpp_period_s
                ),
            ));
        }
        let sonar_timeout_s = match self.sonar_timeout_ms {
            Some(ms) => ms as f64 / 1000.0,
            None => 5.0 * profile.dap_period_s,
        };
        if sonar_timeout_s < 2.0 * profile.dap_period_s {
            return Err(invalid("sonar_timeout_ms", "must be at least two DAP periods".into()));
        }
        let feedback_hz = self.feedback_hz.unwrap_or(50.0);
        if !(feedback_hz.is_finite() && feedback_hz > 0.0 && feedback_hz <= 1.0 / profile.servo_period_s) {
            return Err(invalid(
                "feedback_hz",
                format!(
                    "must be positive and at most the servo rate, {} Hz",
                    1.0 / profile.servo_period_s
                ),
            ));
        }
        let brake_decel_mps2 = self.brake_decel.unwrap_or(profile.limits.max_accel_mps2);
        if !(brake_decel_mps2.is_finite() && brake_decel_mps2 > 0.0) {
            return Err(invalid("brake_decel", "must be a positive deceleration".into()));
        }

        let backend_name = self.backend.as_deref().unwrap_or("sim");
        let load_scenario = |profile: &mut Profile| -> Result<(Scenario, u64), ConfigError> {
            let scenario = match &self.scenario {
                Some(path) => Scenario::load(path)?,
                None => Scenario::parse(BUILTIN_SCENARIO, "built-in cluttered-room.toml")?,
            };
            let seed = self.seed.unwrap_or(scenario.seed);
            // The scenario's `[gains]` apply live as they do in `simulate`.
            profile.gains = crate::simulate::scenario_gains(&scenario, profile.gains)
                .map_err(|e| invalid("scenario", e.to_string()))?;
            Ok((scenario, seed))
        };
        let backend = match backend_name {
            "sim" => {
                let (scenario, seed) = load_scenario(&mut profile)?;
                BackendChoice::Sim {
                    scenario: Box::new(scenario),
                    seed,
                }
            }
            "can" => {
                if self.scenario.is_some() || self.seed.is_some() {
                    return Err(invalid(
                        "scenario",
                        "`scenario` and `seed` are for the simulators; leave them out with `backend = \"can\"`".into(),
                    ));
                }
                BackendChoice::Can {
                    interface: self.can_interface.clone().unwrap_or_else(|| "can0".into()),
                    config: Box::new(CanBackendConfig {
                        odometry: can.odometry,
                        layout: SonarLayout::default(),
                        limits: ModuleLimits::for_scan_period(can.scan_period_s),
                        start_pose: nalgebra::Isometry2::identity(),
                    }),
                }
            }
            "sim-can" => {
                let (scenario, seed) = load_scenario(&mut profile)?;
                let base = CanBaseConfig {
                    ticks_per_m: can.odometry.ticks_per_m,
                    scan_period_s: can.scan_period_s,
                    ..CanBaseConfig::default()
                };
                base.validate()
                    .map_err(|e| invalid("can_scan_period_ms", e.to_string()))?;
                BackendChoice::SimCan {
                    scenario: Box::new(scenario),
                    seed,
                    base: Box::new(base),
                    odometry: can.odometry,
                }
            }
            other => {
                return Err(invalid(
                    "backend",
                    format!("unknown backend `{other}`: this build has `sim`, `can` and `sim-can`"),
                ));
            }
        };
        let camera = camera_settings(self.camera_hz, self.camera_latency_s, self.camera_fov_deg, &backend)?;
        let netem = |field, text: &Option<String>| {
            NetemSpec::load_optional(text.as_deref()).map_err(|e| invalid(field, e.to_string()))
        };
        let impairment = LinkImpairment::robot(
            netem("netem_up", &self.netem_up)?,
            netem("netem_down", &self.netem_down)?,
            self.netem_seed.unwrap_or(LinkImpairment::DEFAULT_SEED),
        );
        let dial = self
            .dial
            .map(|addr| (addr, self.dial_name.unwrap_or_else(|| "operator".into())));
        let listen = match (self.listen, &dial) {
            (Some(addr), _) => Some(addr),
            (None, None) => Some(SocketAddr::from(([0, 0, 0, 0], 4433))),
            (None, Some(_)) => None,
        };
        let autonomous_avoidance = self.autonomous_avoidance.unwrap_or(true);
        if !autonomous_avoidance && !backend.is_simulated() {
            return Err(invalid(
                "autonomous_avoidance",
                "can be switched off only with the simulator backend: it is an experiment setting, and a real \
                 base must avoid obstacles by itself"
                    .into(),
            ));
        }
        Ok(ServeSettings {
            robot_name: self.robot_name.unwrap_or_else(|| "robot".into()),
            listen,
            dial,
            certs: self.certs.unwrap_or_else(|| "certs".into()),
            backend,
            profile,
            method,
            autonomous_avoidance,
            command_timeout_s,
            sonar_timeout_s,
            feedback_period_s: 1.0 / feedback_hz,
            brake_decel_mps2,
            impairment,
            camera,
            record: self.record,
        })
    }
}

/// The `camera_*` options, checked: `None` when the camera is off or the
/// base is real. Given with a real base, they are refused: only the
/// simulator has a world to render.
fn camera_settings(
    hz: Option<f64>,
    latency_s: Option<f64>,
    fov_deg: Option<f64>,
    backend: &BackendChoice,
) -> Result<Option<CameraSettings>, ConfigError> {
    let invalid = |field, why: String| ConfigError::Invalid { field, why };
    if !backend.is_simulated() {
        let given = [
            ("camera_hz", hz.is_some_and(|hz| hz != 0.0)),
            ("camera_latency_s", latency_s.is_some()),
            ("camera_fov_deg", fov_deg.is_some()),
        ];
        if let Some((field, _)) = given.iter().find(|(_, set)| *set) {
            return Err(invalid(
                field,
                "the camera renders the simulator's world: only `backend = \"sim\"` and `\"sim-can\"` have one".into(),
            ));
        }
        return Ok(None);
    }
    let hz = hz.unwrap_or(5.0);
    if !(hz.is_finite() && (0.0..=MAX_CAMERA_HZ).contains(&hz)) {
        return Err(invalid(
            "camera_hz",
            format!("{hz} must be between 0 (off) and {MAX_CAMERA_HZ} frames per second"),
        ));
    }
    let latency_s = latency_s.unwrap_or(0.2);
    if !(latency_s.is_finite() && (0.0..=MAX_CAMERA_LATENCY_S).contains(&latency_s)) {
        return Err(invalid(
            "camera_latency_s",
            format!("{latency_s} s must be between 0 and {MAX_CAMERA_LATENCY_S} s"),
        ));
    }
    let fov_deg = fov_deg.unwrap_or(60.0);
    let fov_rad = fov_deg.to_radians();
    if !(fov_rad > 0.0 && fov_rad <= sim_robot::camera::MAX_FOV_RAD) {
        return Err(invalid(
            "camera_fov_deg",
            format!("{fov_deg}° must be above 0° and at most 170°"),
        ));
    }
    Ok((hz > 0.0).then(|| CameraSettings {
        period_s: 1.0 / hz,
        latency_s,
        fov_rad,
    }))
}

/// The `can_*` options, checked.
struct CanOptions {
    odometry: OdometryConfig,
    scan_period_s: f64,
}

impl CanOptions {
    /// The options for `backend`; refused where they do not apply, so a
    /// setting is never silently ignored.
    fn settle(c: &ServeConfig, backend: &str, dap_period_s: f64) -> Result<CanOptions, ConfigError> {
        let invalid = |field, why: String| ConfigError::Invalid { field, why };
        let given = [
            ("can_interface", c.can_interface.is_some()),
            ("can_ticks_per_m", c.can_ticks_per_m.is_some()),
            ("can_wheel_base_m", c.can_wheel_base_m.is_some()),
            ("can_heading", c.can_heading.is_some()),
            ("can_compass_gain", c.can_compass_gain.is_some()),
            ("can_scan_period_ms", c.can_scan_period_ms.is_some()),
        ];
        let not_for = |allowed: &[&str]| given.iter().find(|(name, set)| *set && !allowed.contains(name));
        let refused = match backend {
            "can" => None,
            "sim-can" => not_for(&[
                "can_ticks_per_m",
                "can_heading",
                "can_compass_gain",
                "can_scan_period_ms",
            ]),
            _ => not_for(&[]),
        };
        if let Some((name, _)) = refused {
            let why = match *name {
                "can_interface" => "only `backend = \"can\"` has an interface",
                "can_wheel_base_m" => {
                    "`sim-can` takes the wheel base from the scenario; only `backend = \"can\"` sets it"
                }
                _ => "applies to `backend = \"can\"` and `\"sim-can\"` only",
            };
            return Err(invalid(name, format!("{why} (backend is `{backend}`)")));
        }
        let heading = match c.can_heading.as_deref().unwrap_or("gyro") {
            "gyro" => HeadingSource::Gyro,
            "encoders" => HeadingSource::Encoders,
            other => {
                return Err(invalid("can_heading", format!("`{other}` is not `gyro` or `encoders`")));
            }
        };
        let defaults = OdometryConfig::default();
        let odometry = OdometryConfig {
            ticks_per_m: c.can_ticks_per_m.unwrap_or(defaults.ticks_per_m),
            wheel_base_m: c.can_wheel_base_m.unwrap_or(defaults.wheel_base_m),
            heading,
            compass_gain: c.can_compass_gain.unwrap_or(defaults.compass_gain),
            ..defaults
        };
        odometry.validate().map_err(|e| {
            let field = match e.name {
                "ticks_per_m" => "can_ticks_per_m",
                "wheel_base_m" => "can_wheel_base_m",
                "compass_gain" => "can_compass_gain",
                _ => "can",
            };
            invalid(field, e.to_string())
        })?;
        let scan_period_s = match c.can_scan_period_ms {
            Some(0) => return Err(invalid("can_scan_period_ms", "must be at least 1 ms".into())),
            Some(ms) => ms as f64 / 1000.0,
            None => dap_period_s,
        };
        Ok(CanOptions {
            odometry,
            scan_period_s,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_the_watchdog_is_within_200_ms() {
        let s = ServeConfig::default().settle().unwrap();
        assert!(s.command_timeout_s <= 0.2, "{}", s.command_timeout_s);
        assert_eq!(s.listen, Some(SocketAddr::from(([0, 0, 0, 0], 4433))));
        assert_eq!(s.method, "collision-vector");
    }

    #[test]
    fn flags_override_the_file_and_bad_values_name_their_field() {
        let file: ServeConfig = toml::from_str("method = \"conventional\"\ncommand_timeout_ms = 180\n").unwrap();
        let flags = ServeConfig {
            command_timeout_ms: Some(120),
            ..Default::default()
        };
        let s = file.clone().overridden_by(flags).settle().unwrap();
        assert_eq!((s.method.as_str(), s.command_timeout_s), ("conventional", 0.12));
        let too_short = ServeConfig {
            command_timeout_ms: Some(20),
            ..Default::default()
        };
        let e = too_short.settle().unwrap_err().to_string();
        assert!(e.contains("command_timeout_ms"), "{e}");
        assert!(toml::from_str::<ServeConfig>("lisen = \"1.2.3.4:5\"").is_err());
        let e = ServeConfig {
            max_speed: Some(f64::NAN),
            ..Default::default()
        }
        .settle()
        .unwrap_err()
        .to_string();
        assert!(e.contains("max_speed_mps"), "{e}");
    }

    #[test]
    fn the_camera_defaults_to_5_hz_200_ms_60_degrees_and_is_checked() {
        let c = ServeConfig::default().settle().unwrap().camera.unwrap();
        assert!((c.period_s - 0.2).abs() < 1e-12 && c.latency_s == 0.2);
        assert!((c.fov_rad - 60f64.to_radians()).abs() < 1e-12);
        let file: ServeConfig = toml::from_str("camera_hz = 2\ncamera_latency_s = 0.5\ncamera_fov_deg = 40\n").unwrap();
        let c = file.settle().unwrap().camera.unwrap();
        assert_eq!((c.period_s, c.latency_s), (0.5, 0.5));
        let off = ServeConfig {
            camera_hz: Some(0.0),
            ..Default::default()
        };
        assert_eq!(off.settle().unwrap().camera, None);
        for (config, field) in [
            (
                ServeConfig {
                    camera_hz: Some(-1.0),
                    ..Default::default()
                },
                "camera_hz",
            ),
            (
                ServeConfig {
                    camera_hz: Some(f64::NAN),
                    ..Default::default()
                },
                "camera_hz",
            ),
            (
                ServeConfig {
                    camera_hz: Some(100.0),
                    ..Default::default()
                },
                "camera_hz",
            ),
            (
                ServeConfig {
                    camera_latency_s: Some(-0.1),
                    ..Default::default()
                },
                "camera_latency_s",
            ),
            (
                ServeConfig {
                    camera_fov_deg: Some(0.0),
                    ..Default::default()
                },
                "camera_fov_deg",
            ),
            (
                ServeConfig {
                    camera_fov_deg: Some(180.0),
                    ..Default::default()
                },
                "camera_fov_deg",
            ),
        ] {
            let e = config.settle().unwrap_err().to_string();
            assert!(e.contains(field), "{e}");
        }
    }

    #[test]
    fn a_real_base_has_no_camera_and_refuses_its_settings() {
        let can = || ServeConfig {
            backend: Some("can".into()),
            ..Default::default()
        };
        assert_eq!(can().settle().unwrap().camera, None);
        let off = ServeConfig {
            camera_hz: Some(0.0),
            ..can()
        };
        assert_eq!(off.settle().unwrap().camera, None);
        let e = ServeConfig {
            camera_fov_deg: Some(40.0),
            ..can()
        }
        .settle()
        .unwrap_err()
        .to_string();
        assert!(e.contains("camera_fov_deg") && e.contains("sim"), "{e}");
    }

    #[test]
    fn the_robot_sends_down_and_receives_up_and_no_impairment_is_the_default() {
        assert!(ServeConfig::default().settle().unwrap().impairment.is_none());
        let file: ServeConfig = toml::from_str("netem_up = \"delay 10ms\"\nnetem_seed = 9\n").unwrap();
        let flags = ServeConfig {
            netem_down: Some("delay 30ms".into()),
            ..Default::default()
        };
        let i = file.overridden_by(flags).settle().unwrap().impairment;
        assert_eq!(i.ingress, "delay 10ms".parse().unwrap());
        assert_eq!(i.egress, "delay 30ms".parse().unwrap());
        assert_eq!(i.seed, 9);
    }
}

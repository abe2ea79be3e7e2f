//! TOML scenario files: a world, a robot, a scripted operator and optional
//! gain and sonar overrides.
//!
//! The file is read into raw `deny_unknown_fields` structs, then checked and
//! converted once into a typed [`Scenario`] ("parse, don't validate"). Every
//! error names the file, the 1-based line and column, and the field path
//! (array indices are 0-based, e.g. `obstacle[2].circle.radius`).
//!
//! # Format
//!
//! ```toml
//! name = "fig11-two-obstacles"   # required, non-empty
//! duration_s = 120.0             # required, 0 < d <= 3600: simulated time limit
//! seed = 1                       # optional (default 0): noise seed
//!
//! [robot]                        # required
//! start = [0.0, 0.0]             # required: centre, metres, world frame
//! heading_deg = 45.0             # default 0: CCW from world +x
//! radius_m = 0.2                 # default 0.2, > 0: the robot is a disc
//! wheel_base_m = 0.35            # default 0.35, > 0: l in eq 7
//! slip_sd = 0.0                  # default 0, >= 0: relative wheel slip per step
//! encoder_noise_sd = 0.0         # default 0, >= 0: relative encoder error per step
//!
//! [operator]                     # required
//! waypoints = [[4.0, 4.0]]       # required, >= 1 point; the last is the goal
//! speed_mps = 0.15               # default 0.15, > 0: stick speed
//! goal_tolerance_m = 0.2         # default 0.2, > 0: goal reached within this
//!
//! [[obstacle]]                   # any number; exactly one shape key each:
//! circle = { center = [2.0, 2.4], radius = 0.3 }          # radius > 0
//! # wall = { from = [0.0, 5.0], to = [5.0, 5.0] }         # distinct ends
//! # polygon = { points = [[3.0, 0.5], [3.5, 0.5], [3.5, 1.0]] }  # >= 3 points, closed
//! # and at most one motion key (default: static):
//! # velocity = [0.1, 0.0]                                 # constant, m/s
//! # path = { waypoints = [[1.0, 3.0], [3.0, 3.0]], speed_mps = 0.2, looped = true }
//! #   path: >= 2 waypoints, speed_mps >= 0, looped default false. The shape's
//! #   reference point (circle centre, wall `from`, first polygon point) is
//! #   displaced by (position along the path − first waypoint), so place the
//! #   shape at the first waypoint.
//!
//! [gains]                        # optional, each key optional: k_r, d_r, k_o,
//! k_o = 15.0                     # d_o (>= 0), m_s, rho_o (> 0)
//!
//! [sonar]                        # optional overrides of sonar::SonarConfig;
//! noise_sd_m = 0.02              # unspecified keys keep the Polaroid defaults
//! ```

use std::ops::Range;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry2, Point2};
use serde::Deserialize;
use toml::Spanned;
use toml::de::{DeTable, DeValue};

use crate::geometry::Shape;
use crate::plant::PlantConfig;
use crate::sonar::SonarConfig;
use crate::world::{Motion, Obstacle, World};

/// A validated scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// Short name, used in reports and plot titles.
    pub name: String,
    /// Simulated time limit, seconds.
    pub duration_s: f64,
    /// Seed for all noise (sonar, plant).
    pub seed: u64,
    /// The robot.
    pub robot: RobotSpec,
    /// The scripted operator.
    pub operator: OperatorSpec,
    /// Obstacles, converted to world types.
    pub obstacles: Vec<Obstacle>,
    /// Controller gain overrides.
    pub gains: GainOverrides,
    /// The sonar ring (defaults with the file's overrides).
    pub sonar: SonarConfig,
}

/// The robot's start and build.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotSpec {
    /// Start centre, world frame.
    pub start: Point2<f64>,
    /// Start heading, radians CCW from world +x.
    pub heading_rad: f64,
    /// Radius of the robot's disc.
    pub radius_m: f64,
    /// Wheel base l (eq 7).
    pub wheel_base_m: f64,
    /// Relative wheel slip standard deviation per step.
    pub slip_sd: f64,
    /// Relative encoder error standard deviation per step.
    pub encoder_noise_sd: f64,
}

/// What the scripted operator does.
#[derive(Debug, Clone, PartialEq)]
pub struct OperatorSpec {
    /// Waypoints in order; the last is the goal. Never empty.
    pub waypoints: Vec<Point2<f64>>,
    /// Requested speed.
    pub speed_mps: f64,
    /// Distance at which the goal counts as reached.
    pub goal_tolerance_m: f64,
}

/// Optional overrides of the controller gains (the integrator's defaults
/// apply to any left `None`).
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainOverrides {
    /// Reference spring K_r.
    pub k_r: Option<f64>,
    /// Reference damper D_r.
    pub d_r: Option<f64>,
    /// Obstacle spring K_o.
    pub k_o: Option<f64>,
    /// Obstacle damper D_o.
    pub d_o: Option<f64>,
    /// Virtual mass M_s.
    pub m_s: Option<f64>,
    /// Obstacle influence range ρ_o.
    pub rho_o: Option<f64>,
}

/// Why a scenario could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("{}: cannot read scenario file: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is not valid TOML, does not match the format, or holds a
    /// value out of range.
    #[error(
        "{file}:{line}:{column}: {}{message}",
        field.as_ref().map(|f| format!("field `{f}`: ")).unwrap_or_default()
    )]
    Parse {
        /// The file name as given.
        file: String,
        /// 1-based line (0 when the parser gave no position).
        line: usize,
        /// 1-based column in characters (0 when unknown).
        column: usize,
        /// Dotted path of the offending field, when known.
        field: Option<String>,
        /// What is wrong.
        message: String,
    },
}

impl Scenario {
    /// Read and parse a scenario file.
    pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            path: path.to_owned(),
            source,
        })?;
        Scenario::parse(&text, &path.display().to_string())
    }

    /// Parse scenario text; `origin` (usually the file name) prefixes errors.
    pub fn parse(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
        let ctx = Ctx { text, origin };
        let raw: RawScenario = toml::from_str(text).map_err(|e| {
            let span = e.span();
            let field = span.as_ref().and_then(|s| field_at(text, s.start));
            ctx.error(span, field, e.message().to_owned())
        })?;
        raw.validate(&ctx)
    }

    /// The world of this scenario's obstacles.
    pub fn world(&self) -> World {
        World::new(self.obstacles.clone())
    }

    /// The robot's start pose.
    pub fn start_pose(&self) -> Isometry2<f64> {
        Isometry2::new(self.robot.start.coords, self.robot.heading_rad)
    }

    /// Plant parameters for the robot.
    pub fn plant_config(&self) -> PlantConfig {
        PlantConfig {
            wheel_base_m: self.robot.wheel_base_m,
            slip_sd: self.robot.slip_sd,
            encoder_noise_sd: self.robot.encoder_noise_sd,
        }
    }
}

/// Source text and name, to turn spans into located errors.
struct Ctx<'a> {
    text: &'a str,
    origin: &'a str,
}

impl Ctx<'_> {
    fn error(&self, span: Option<Range<usize>>, field: Option<String>, message: String) -> ScenarioError {
        let (line, column) = span.map_or((0, 0), |s| line_column(self.text, s.start));
        ScenarioError::Parse {
            file: self.origin.to_owned(),
            line,
            column,
            field,
            message,
        }
    }

    fn invalid(&self, span: Range<usize>, field: impl Into<String>, message: &str) -> ScenarioError {
        self.error(Some(span), Some(field.into()), message.to_owned())
    }
}

/// 1-based line and column (in characters) of a byte offset.
fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let mut offset = offset.min(text.len());
    while !text.is_char_boundary(offset) {
        offset -= 1;
    }
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    (line, before[line_start..].chars().count() + 1)
}

/// Dotted path of the innermost key or value whose span holds `offset`, found
/// by re-reading the document with spans (the deserializer's error carries
/// only the position).
fn field_at(text: &str, offset: usize) -> Option<String> {
    let (doc, _) = DeTable::parse_recoverable(text);
    let mut best: Option<(usize, String)> = None;
    walk_table(doc.get_ref(), "", offset, &mut best);
    best.map(|(_, path)| path)
}

/// Span of the key at a dotted path, to point validation errors of whole
/// deserialised tables (gains, sonar) at the offending line.
fn key_span(text: &str, path: &str) -> Option<Range<usize>> {
    let (doc, _) = DeTable::parse_recoverable(text);
    let mut table = doc.get_ref();
    let mut parts = path.split('.').peekable();
    while let Some(part) = parts.next() {
        let (key, value) = table.get_key_value(part)?;
        if parts.peek().is_none() {
            return Some(key.span());
        }
        table = value.get_ref().as_table()?;
    }
    None
}

fn consider(span: Range<usize>, path: &str, offset: usize, best: &mut Option<(usize, String)>) {
    let contains = span.start <= offset && (offset < span.end || span.is_empty() && offset == span.start);
    if contains && best.as_ref().is_none_or(|(len, _)| span.len() <= *len) {
        *best = Some((span.len(), path.to_owned()));
    }
}

fn walk_table(table: &DeTable<'_>, prefix: &str, offset: usize, best: &mut Option<(usize, String)>) {
    for (key, value) in table {
        let path = if prefix.is_empty() {
            key.get_ref().to_string()
        } else {
            format!("{prefix}.{}", key.get_ref())
        };
        consider(key.span(), &path, offset, best);
        walk_value(value, &path, offset, best);
    }
}

fn walk_value(value: &Spanned<DeValue<'_>>, path: &str, offset: usize, best: &mut Option<(usize, String)>) {
    consider(value.span(), path, offset, best);
    match value.get_ref() {
        DeValue::Table(t) => walk_table(t, path, offset, best),
        DeValue::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                walk_value(item, &format!("{path}[{i}]"), offset, best);
            }
        }
        _ => {}
    }
}

type RawPoint = [f64; 2];

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    name: Spanned<String>,
    duration_s: Spanned<f64>,
    #[serde(default)]
    seed: u64,
    robot: RawRobot,
    operator: RawOperator,
    #[serde(default)]
    obstacle: Vec<Spanned<RawObstacle>>,
    #[serde(default)]
    gains: Option<Spanned<GainOverrides>>,
    #[serde(default)]
    sonar: Option<Spanned<SonarConfig>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobot {
    start: Spanned<RawPoint>,
    heading_deg: Option<Spanned<f64>>,
    radius_m: Option<Spanned<f64>>,
    wheel_base_m: Option<Spanned<f64>>,
    slip_sd: Option<Spanned<f64>>,
    encoder_noise_sd: Option<Spanned<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawOperator {
    waypoints: Spanned<Vec<RawPoint>>,
    speed_mps: Option<Spanned<f64>>,
    goal_tolerance_m: Option<Spanned<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawObstacle {
    circle: Option<Spanned<RawCircle>>,
    wall: Option<Spanned<RawWall>>,
    polygon: Option<Spanned<RawPolygon>>,
    velocity: Option<Spanned<RawPoint>>,
    path: Option<Spanned<RawPath>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCircle {
    center: Spanned<RawPoint>,
    radius: Spanned<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWall {
    from: Spanned<RawPoint>,
    to: Spanned<RawPoint>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPolygon {
    points: Spanned<Vec<RawPoint>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPath {
    waypoints: Spanned<Vec<RawPoint>>,
    speed_mps: Spanned<f64>,
    #[serde(default)]
    looped: bool,
}

/// How a number must compare with zero.
#[derive(Clone, Copy)]
enum Sign {
    Positive,
    NonNegative,
    Any,
}

fn number(ctx: &Ctx, v: &Spanned<f64>, field: &str, sign: Sign) -> Result<f64, ScenarioError> {
    let x = *v.get_ref();
    let msg = match sign {
        _ if !x.is_finite() => Some("must be a finite number"),
        Sign::Positive if x <= 0.0 => Some("must be positive"),
        Sign::NonNegative if x < 0.0 => Some("must not be negative"),
        _ => None,
    };
    match msg {
        Some(m) => Err(ctx.invalid(v.span(), field, m)),
        None => Ok(x),
    }
}

fn optional(ctx: &Ctx, v: &Option<Spanned<f64>>, field: &str, sign: Sign, default: f64) -> Result<f64, ScenarioError> {
    v.as_ref().map_or(Ok(default), |v| number(ctx, v, field, sign))
}

fn point(ctx: &Ctx, v: &Spanned<RawPoint>, field: &str) -> Result<Point2<f64>, ScenarioError> {
    points_in(ctx, std::slice::from_ref(v.get_ref()), v.span(), field, false).map(|p| p[0])
}

/// Points of an array; a non-finite one is reported at the array's span
/// with its index in the field path.
fn points_in(
    ctx: &Ctx,
    raw: &[RawPoint],
    span: Range<usize>,
    field: &str,
    indexed: bool,
) -> Result<Vec<Point2<f64>>, ScenarioError> {
    raw.iter()
        .enumerate()
        .map(|(i, [x, y])| {
            if x.is_finite() && y.is_finite() {
                Ok(Point2::new(*x, *y))
            } else {
                let f = if indexed {
                    format!("{field}[{i}]")
                } else {
                    field.to_owned()
                };
                Err(ctx.invalid(span.clone(), f, "coordinates must be finite numbers"))
            }
        })
        .collect()
}

/// Longest simulated time a scenario may ask for (s): an hour of 10 ms
/// servo periods is a 36 MB trace.
pub const MAX_DURATION_S: f64 = 3600.0;

impl RawScenario {
    fn validate(self, ctx: &Ctx) -> Result<Scenario, ScenarioError> {
        if self.name.get_ref().trim().is_empty() {
            return Err(ctx.invalid(self.name.span(), "name", "must not be empty"));
        }
        let duration_s = number(ctx, &self.duration_s, "duration_s", Sign::Positive)?;
        if duration_s > MAX_DURATION_S {
            return Err(ctx.invalid(
                self.duration_s.span(),
                "duration_s",
                "must be at most 3600 s: a run is kept in memory, one row per servo period",
            ));
        }
        let r = &self.robot;
        let robot = RobotSpec {
            start: point(ctx, &r.start, "robot.start")?,
            heading_rad: optional(ctx, &r.heading_deg, "robot.heading_deg", Sign::Any, 0.0)?.to_radians(),
            radius_m: optional(ctx, &r.radius_m, "robot.radius_m", Sign::Positive, 0.2)?,
            wheel_base_m: optional(ctx, &r.wheel_base_m, "robot.wheel_base_m", Sign::Positive, 0.35)?,
            slip_sd: optional(ctx, &r.slip_sd, "robot.slip_sd", Sign::NonNegative, 0.0)?,
            encoder_noise_sd: optional(
                ctx,
                &r.encoder_noise_sd,
                "robot.encoder_noise_sd",
                Sign::NonNegative,
                0.0,
            )?,
        };
        let o = &self.operator;
        let waypoints = points_in(
            ctx,
            o.waypoints.get_ref(),
            o.waypoints.span(),
            "operator.waypoints",
            true,
        )?;
        if waypoints.is_empty() {
            return Err(ctx.invalid(
                o.waypoints.span(),
                "operator.waypoints",
                "needs at least one waypoint (the last is the goal)",
            ));
        }
        let operator = OperatorSpec {
            waypoints,
            speed_mps: optional(ctx, &o.speed_mps, "operator.speed_mps", Sign::Positive, 0.15)?,
            goal_tolerance_m: optional(
                ctx,
                &o.goal_tolerance_m,
                "operator.goal_tolerance_m",
                Sign::Positive,
                0.2,
            )?,
        };
        let obstacles = self
            .obstacle
            .iter()
            .enumerate()
            .map(|(i, ob)| validate_obstacle(ctx, ob, &format!("obstacle[{i}]")))
            .collect::<Result<Vec<_>, _>>()?;
        let gains = match self.gains {
            Some(g) => validate_gains(ctx, g)?,
            None => GainOverrides::default(),
        };
        let sonar = match self.sonar {
            Some(s) => {
                let span = s.span();
                let s = s.into_inner();
                s.validate().map_err(|e| {
                    let field = format!("sonar.{}", e.field);
                    let span = key_span(ctx.text, &field).unwrap_or(span);
                    ctx.invalid(span, field, &e.message)
                })?;
                s
            }
            None => SonarConfig::default(),
        };
        Ok(Scenario {
            name: self.name.into_inner(),
            duration_s,
            seed: self.seed,
            robot,
            operator,
            obstacles,
            gains,
            sonar,
        })
    }
}

fn validate_gains(ctx: &Ctx, g: Spanned<GainOverrides>) -> Result<GainOverrides, ScenarioError> {
    let span = g.span();
    let g = g.into_inner();
    let checks = [
        ("k_r", g.k_r, Sign::NonNegative),
        ("d_r", g.d_r, Sign::NonNegative),
        ("k_o", g.k_o, Sign::NonNegative),
        ("d_o", g.d_o, Sign::NonNegative),
        ("m_s", g.m_s, Sign::Positive),
        ("rho_o", g.rho_o, Sign::Positive),
    ];
    for (name, value, sign) in checks {
        if let Some(v) = value {
            let field = format!("gains.{name}");
            let at = key_span(ctx.text, &field).unwrap_or(span.clone());
            number(ctx, &Spanned::new(at, v), &field, sign)?;
        }
    }
    Ok(g)
}

fn validate_obstacle(ctx: &Ctx, ob: &Spanned<RawObstacle>, field: &str) -> Result<Obstacle, ScenarioError> {
    let raw = ob.get_ref();
    let given = [raw.circle.is_some(), raw.wall.is_some(), raw.polygon.is_some()];
    if given.iter().filter(|g| **g).count() != 1 {
        return Err(ctx.invalid(
            ob.span(),
            field,
            "needs exactly one shape: `circle`, `wall` or `polygon`",
        ));
    }
    let shape = if let Some(c) = &raw.circle {
        let c = c.get_ref();
        Shape::Circle {
            center: point(ctx, &c.center, &format!("{field}.circle.center"))?,
            radius: number(ctx, &c.radius, &format!("{field}.circle.radius"), Sign::Positive)?,
        }
    } else if let Some(w) = &raw.wall {
        let a = point(ctx, &w.get_ref().from, &format!("{field}.wall.from"))?;
        let b = point(ctx, &w.get_ref().to, &format!("{field}.wall.to"))?;
        if (b - a).norm() <= 1e-9 {
            return Err(ctx.invalid(w.span(), format!("{field}.wall"), "`from` and `to` must differ"));
        }
        Shape::Segment { a, b }
    } else if let Some(p) = &raw.polygon {
        let pts = &p.get_ref().points;
        let f = format!("{field}.polygon.points");
        let points = points_in(ctx, pts.get_ref(), pts.span(), &f, true)?;
        if points.len() < 3 {
            return Err(ctx.invalid(pts.span(), f, "a polygon needs at least 3 points"));
        }
        let area2: f64 = crate::geometry::edges(&points)
            .map(|(a, b)| a.x * b.y - b.x * a.y)
            .sum();
        if area2.abs() <= 1e-12 {
            return Err(ctx.invalid(pts.span(), f, "the polygon has no area"));
        }
        Shape::Polygon { points }
    } else {
        // Unreachable: exactly one shape was checked above.
        return Err(ctx.invalid(ob.span(), field, "needs a shape"));
    };
    let motion = match (&raw.velocity, &raw.path) {
        (Some(_), Some(_)) => {
            return Err(ctx.invalid(ob.span(), field, "give either `velocity` or `path`, not both"));
        }
        (Some(v), None) => {
            let velocity = point(ctx, v, &format!("{field}.velocity"))?.coords;
            Motion::Constant { velocity }
        }
        (None, Some(p)) => {
            let p = p.get_ref();
            let f = format!("{field}.path.waypoints");
            let waypoints = points_in(ctx, p.waypoints.get_ref(), p.waypoints.span(), &f, true)?;
            if waypoints.len() < 2 {
                return Err(ctx.invalid(p.waypoints.span(), f, "a path needs at least 2 waypoints"));
            }
            Motion::Path {
                waypoints,
                speed_mps: number(ctx, &p.speed_mps, &format!("{field}.path.speed_mps"), Sign::NonNegative)?,
                looped: p.looped,
            }
        }
        (None, None) => Motion::Static,
    };
    Ok(Obstacle { shape, motion })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_column_counts_from_one() {
        let text = "a = 1\nbé = 2\n";
        assert_eq!(line_column(text, 0), (1, 1));
        assert_eq!(line_column(text, 6), (2, 1));
        assert_eq!(line_column(text, 9), (2, 3));
    }

    #[test]
    fn field_path_of_nested_key() {
        let text = "[[obstacle]]\ncircle = { center = [0, 0], radius = 1 }\n[[obstacle]]\ncircle = { center = [0, 0], radius = 2 }\n";
        let at = text.rfind("radius").unwrap();
        assert_eq!(field_at(text, at).as_deref(), Some("obstacle[1].circle.radius"));
    }
}

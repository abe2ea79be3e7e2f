//! SVG plots of a run: the trajectory in the style of the seed's Fig.
//! 11/12/14 (obstacles, the operator's route, the robot's path with its disc
//! every k steps, collision vectors and contacts; metres on both axes at the
//! same scale), and the seed's Fig. 19 (X_m, velocities and F_b against
//! time), which the lab draws from a simulated run and `operator-station
//! replay` from a recording.
//!
//! Text uses plotters' built-in font handling (no `ttf` feature), which
//! writes SVG `<text>` elements and leaves glyphs to the viewer.

use nalgebra::{Point2, Vector2};
use plotters::prelude::*;

use crate::geometry::Shape;

/// Plot area size limit in pixels (the longer axis fills it).
const MAX_PLOT_W: f64 = 800.0;
const MAX_PLOT_H: f64 = 700.0;
/// Pixels around the plot area: title, margins, axis labels.
const TITLE_H: u32 = 30;
/// Room kept for the legend (px): its width beside a tall scene, its height
/// above a wide one.
const LEGEND_W: u32 = 210;
const LEGEND_H: u32 = 240;
const MARGIN: u32 = 10;
const X_LABEL_H: u32 = 40;
const Y_LABEL_W: u32 = 55;
/// Empty border around the data, metres.
const DATA_MARGIN_M: f64 = 0.5;

const OBSTACLE_FILL: RGBColor = RGBColor(190, 190, 190);
const OBSTACLE_EDGE: RGBColor = RGBColor(110, 110, 110);
const ROUTE: RGBColor = RGBColor(60, 60, 60);
const PATH: RGBColor = RGBColor(30, 90, 220);
const DISC: RGBColor = RGBColor(120, 150, 230);
const VECTOR: RGBColor = RGBColor(245, 140, 20);
const MOVING: RGBColor = RGBColor(150, 60, 160);
/// Fig. 19's two lines per panel (first, second value).
const FIG19_LINES: [RGBColor; 2] = [RGBColor(200, 60, 40), RGBColor(30, 110, 210)];
/// Fig. 19's size: 900 px wide, a 36 px title, 724 px for three panels.
const FIG19_W: u32 = 900;
const FIG19_TITLE_H: u32 = 36;
const FIG19_THREE_PANELS_H: u32 = 724;

/// Plotting failed (a backend drawing error).
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// plotters reported an error while drawing.
    #[error("drawing the plot failed: {0}")]
    Draw(String),
}

fn draw_err<E: std::fmt::Display>(e: E) -> PlotError {
    PlotError::Draw(e.to_string())
}

/// Everything to draw for one run.
#[derive(Debug, Clone)]
pub struct TrajectoryPlot<'a> {
    /// Title above the plot.
    pub title: String,
    /// Obstacles at their start positions (grey, filled).
    pub shapes: Vec<Shape>,
    /// Traces of moving obstacles (dashed).
    pub moving_paths: Vec<Vec<Point2<f64>>>,
    /// Moving obstacles where they were at a moment worth showing (the
    /// closest approach), drawn as outlines, with the robot's disc then.
    pub ghosts: Vec<Shape>,
    /// The operator's reference polyline (dashed); its last point is the goal.
    pub route: &'a [Point2<f64>],
    /// Robot centre trajectory (blue); its first point is the start.
    pub path: &'a [Point2<f64>],
    /// Robot disc every k steps (centre, radius): the seed's small circles.
    pub discs: &'a [(Point2<f64>, f64)],
    /// Collision vectors: base point (echo or obstacle point) and the vector
    /// from it to the robot centre (orange arrows).
    pub vectors: &'a [(Point2<f64>, Vector2<f64>)],
    /// Where contacts began (red crosses).
    pub collisions: &'a [Point2<f64>],
}

/// Two values at one instant (s): forward and left, or u and offset·ω.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedPair {
    /// Time (s) from the start of the run.
    pub t: f64,
    /// The two values.
    pub v: [f64; 2],
}

impl TimedPair {
    /// `v` at `t`.
    pub fn new(t: f64, v: [f64; 2]) -> Self {
        TimedPair { t, v }
    }
}

/// The seed's Fig. 19 for one run: X_m, the robot's velocities and F_b
/// against time, one panel each, and τ_b in a fourth when given. Each panel
/// has its own samples because a recording holds the stick and the feedback
/// at different rates; an empty panel says that it was not recorded.
#[derive(Debug, Clone, Default)]
pub struct Fig19Plot {
    /// Title above the panels.
    pub title: String,
    /// X_m as the operator held it: forward, left (stick units).
    pub x_m: Vec<TimedPair>,
    /// The robot's forward speed u and its control point's sideways speed
    /// offset · ω (m/s).
    pub velocity: Vec<TimedPair>,
    /// F_b as the operator station heard it: forward, left (N).
    pub force: Vec<TimedPair>,
    /// τ_b as rendered: forward, left; empty draws no panel (the lab's
    /// figure has three).
    pub torque: Vec<TimedPair>,
}

/// One Fig. 19 panel: title, unit, the two lines' names and the samples.
struct Panel<'a> {
    name: &'static str,
    unit: &'static str,
    lines: [&'static str; 2],
    samples: &'a [TimedPair],
}

impl Fig19Plot {
    /// Render the plot as an SVG document.
    pub fn to_svg(&self) -> Result<String, PlotError> {
        let mut panels = vec![
            Panel {
                name: "joystick X_m",
                unit: "stick",
                lines: ["forward", "left"],
                samples: &self.x_m,
            },
            Panel {
                name: "robot velocity",
                unit: "m/s",
                lines: ["forward u", "sideways offset·ω"],
                samples: &self.velocity,
            },
            Panel {
                name: "force feedback F_b",
                unit: "N",
                lines: ["forward", "left"],
                samples: &self.force,
            },
        ];
        if !self.torque.is_empty() {
            panels.push(Panel {
                name: "rendered torque τ_b",
                unit: "stick",
                lines: ["forward", "left"],
                samples: &self.torque,
            });
        }
        let every = || panels.iter().flat_map(|p| p.samples.iter());
        let t_end = every()
            .map(|s| s.t)
            .fold(None, |m: Option<f64>, t| Some(m.map_or(t, |m| m.max(t))));
        let t_end = t_end.map_or(1.0, |t| t.max(1e-3));
        let height = FIG19_TITLE_H + FIG19_THREE_PANELS_H * panels.len() as u32 / 3;
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, (FIG19_W, height)).into_drawing_area();
            root.fill(&WHITE).map_err(draw_err)?;
            let (head, body) = root.split_vertically(FIG19_TITLE_H);
            head.titled(&self.title, ("sans-serif", 20)).map_err(draw_err)?;
            let areas = body.split_evenly((panels.len(), 1));
            for (area, panel) in areas.iter().zip(&panels) {
                let values = panel.samples.iter().flat_map(|s| s.v);
                let (y0, y1) = axis_range(values, true);
                let y0 = y0.min(-y1 * 0.1);
                let caption = if panel.samples.is_empty() {
                    format!("{}: not recorded", panel.name)
                } else {
                    panel.name.to_string()
                };
                let mut chart = ChartBuilder::on(area)
                    .caption(caption, ("sans-serif", 15))
                    .margin(8)
                    .x_label_area_size(30)
                    .y_label_area_size(55)
                    .build_cartesian_2d(0.0..t_end, y0..y1)
                    .map_err(draw_err)?;
                chart
                    .configure_mesh()
                    .x_desc("t (s)")
                    .y_desc(panel.unit)
                    .light_line_style(RGBColor(235, 235, 235))
                    .draw()
                    .map_err(draw_err)?;
                for (i, (label, colour)) in panel.lines.iter().zip(FIG19_LINES).enumerate() {
                    chart
                        .draw_series(LineSeries::new(
                            panel.samples.iter().map(|s| (s.t, s.v[i])),
                            colour.stroke_width(1),
                        ))
                        .map_err(draw_err)?
                        .label(*label)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2)));
                }
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .position(SeriesLabelPosition::UpperRight)
                    .draw()
                    .map_err(draw_err)?;
            }
            root.present().map_err(draw_err)?;
        }
        Ok(svg)
    }
}

/// An axis range that holds every finite value with 5 % to spare (and
/// zero, when asked, so that a sign is visible); about 0…1 when there is none.
pub fn axis_range(values: impl Iterator<Item = f64>, include_zero: bool) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if include_zero {
        lo = lo.min(0.0);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        hi = lo + 1.0;
    }
    let pad = (hi - lo) * 0.05;
    (if include_zero && lo >= 0.0 { 0.0 } else { lo - pad }, hi + pad)
}

/// Axis-aligned bounds of the data.
struct Bounds {
    min: Point2<f64>,
    max: Point2<f64>,
}

impl Bounds {
    fn new() -> Self {
        Bounds {
            min: Point2::new(f64::INFINITY, f64::INFINITY),
            max: Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
        }
    }

    fn add(&mut self, p: Point2<f64>, r: f64) {
        if p.x.is_finite() && p.y.is_finite() && r.is_finite() {
            self.min = Point2::new(self.min.x.min(p.x - r), self.min.y.min(p.y - r));
            self.max = Point2::new(self.max.x.max(p.x + r), self.max.y.max(p.y + r));
        }
    }

    /// With a margin, or a default square when nothing was added.
    fn padded(&self) -> (Point2<f64>, Point2<f64>) {
        if self.min.x > self.max.x {
            return (Point2::new(-1.0, -1.0), Point2::new(1.0, 1.0));
        }
        let m = Vector2::new(DATA_MARGIN_M, DATA_MARGIN_M);
        (self.min - m, self.max + m)
    }
}

fn circle_outline(c: Point2<f64>, r: f64) -> Vec<(f64, f64)> {
    (0..48)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 48.0;
            (c.x + r * a.cos(), c.y + r * a.sin())
        })
        .collect()
}

fn xy(p: &Point2<f64>) -> (f64, f64) {
    (p.x, p.y)
}

impl TrajectoryPlot<'_> {
    fn bounds(&self) -> Bounds {
        let mut b = Bounds::new();
        for s in self.shapes.iter().chain(&self.ghosts) {
            match s {
                Shape::Circle { center, radius } => b.add(*center, *radius),
                Shape::Segment { a, b: end } => {
                    b.add(*a, 0.0);
                    b.add(*end, 0.0);
                }
                Shape::Polygon { points } => points.iter().for_each(|p| b.add(*p, 0.0)),
            }
        }
        let points = self.moving_paths.iter().flatten();
        points
            .chain(self.route)
            .chain(self.path)
            .chain(self.collisions)
            .for_each(|p| b.add(*p, 0.0));
        self.discs.iter().for_each(|(c, r)| b.add(*c, *r));
        for (p, v) in self.vectors {
            b.add(*p, 0.0);
            b.add(p + v, 0.0);
        }
        b
    }

    /// Render the plot as an SVG document.
    pub fn to_svg(&self) -> Result<String, PlotError> {
        let (lo, mut hi) = self.bounds().padded();
        let (dx, dy) = (hi.x - lo.x, hi.y - lo.y);
        // One scale for both axes: metres look like metres.
        let px_per_m = (MAX_PLOT_W / dx).min(MAX_PLOT_H / dy);
        let mut plot_w = (dx * px_per_m).round().max(1.0) as u32;
        let mut plot_h = (dy * px_per_m).round().max(1.0) as u32;
        // The legend gets space of its own, beside a tall scene or above a
        // wide one, so that it never hides what happened.
        let legend_position = if plot_h >= LEGEND_H {
            plot_w += LEGEND_W;
            hi.x += f64::from(LEGEND_W) / px_per_m;
            SeriesLabelPosition::UpperRight
        } else {
            plot_h += LEGEND_H;
            hi.y += f64::from(LEGEND_H) / px_per_m;
            SeriesLabelPosition::UpperLeft
        };
        let width = plot_w + Y_LABEL_W + 2 * MARGIN;
        let height = plot_h + X_LABEL_H + 2 * MARGIN + TITLE_H;
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, (width, height)).into_drawing_area();
            root.fill(&WHITE).map_err(draw_err)?;
            let (top, body) = root.split_vertically(TITLE_H);
            top.draw_text(
                &self.title,
                &("sans-serif", 26).into_font().color(&BLACK),
                (MARGIN as i32 + Y_LABEL_W as i32, 8),
            )
            .map_err(draw_err)?;
            let mut chart = ChartBuilder::on(&body)
                .margin(MARGIN)
                .x_label_area_size(X_LABEL_H)
                .y_label_area_size(Y_LABEL_W)
                .build_cartesian_2d(lo.x..hi.x, lo.y..hi.y)
                .map_err(draw_err)?;
            chart
                .configure_mesh()
                .x_desc("x [m]")
                .y_desc("y [m]")
                .label_style(("sans-serif", 15))
                .axis_desc_style(("sans-serif", 16))
                .light_line_style(WHITE.mix(0.0))
                .bold_line_style(BLACK.mix(0.08))
                .draw()
                .map_err(draw_err)?;
            self.draw_obstacles(&mut chart)?;
            self.draw_lines(&mut chart, px_per_m)?;
            self.draw_markers(&mut chart)?;
            chart
                .configure_series_labels()
                .position(legend_position)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.3))
                .label_font(("sans-serif", 15))
                .draw()
                .map_err(draw_err)?;
            root.present().map_err(draw_err)?;
        }
        Ok(svg)
    }

    fn draw_obstacles<DB: DrawingBackend>(
        &self,
        chart: &mut ChartContext<
            '_,
            DB,
            Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
        >,
    ) -> Result<(), PlotError> {
        let fill = OBSTACLE_FILL.filled();
        let edge = OBSTACLE_EDGE.stroke_width(1);
        let wall = OBSTACLE_EDGE.stroke_width(4);
        let mut labelled = false;
        for s in &self.shapes {
            let outline: Vec<(f64, f64)> = match s {
                Shape::Circle { center, radius } => circle_outline(*center, *radius),
                Shape::Polygon { points } => points.iter().map(xy).collect(),
                Shape::Segment { a, b } => {
                    chart
                        .draw_series(std::iter::once(PathElement::new(vec![xy(a), xy(b)], wall)))
                        .map_err(draw_err)?;
                    continue;
                }
            };
            let mut closed = outline.clone();
            closed.extend(outline.first().copied());
            let series = chart
                .draw_series(std::iter::once(Polygon::new(outline, fill)))
                .map_err(draw_err)?;
            if !labelled {
                series
                    .label("obstacle (at t = 0)")
                    .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 16, y + 5)], fill));
                labelled = true;
            }
            chart
                .draw_series(std::iter::once(PathElement::new(closed, edge)))
                .map_err(draw_err)?;
        }
        for (i, ghost) in self.ghosts.iter().enumerate() {
            let outline: Vec<(f64, f64)> = match ghost {
                Shape::Circle { center, radius } => circle_outline(*center, *radius),
                Shape::Polygon { points } => points.iter().map(xy).collect(),
                Shape::Segment { a, b } => vec![xy(a), xy(b)],
            };
            let mut closed = outline.clone();
            closed.extend(outline.first().copied());
            let style = MOVING.stroke_width(2);
            let series = chart
                .draw_series(std::iter::once(PathElement::new(closed, style)))
                .map_err(draw_err)?;
            if i == 0 {
                series
                    .label("moving obstacle at closest approach")
                    .legend(move |(x, y)| Circle::new((x + 8, y), 5, style));
            }
        }
        for (i, trace) in self.moving_paths.iter().enumerate() {
            let style = MOVING.stroke_width(1);
            let series = chart
                .draw_series(DashedLineSeries::new(trace.iter().map(xy), 6, 4, style))
                .map_err(draw_err)?;
            if i == 0 {
                series
                    .label("moving obstacle path")
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], style));
            }
        }
        Ok(())
    }

    fn draw_lines<DB: DrawingBackend>(
        &self,
        chart: &mut ChartContext<
            '_,
            DB,
            Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
        >,
        px_per_m: f64,
    ) -> Result<(), PlotError> {
        if !self.route.is_empty() {
            let style = ROUTE.stroke_width(1);
            chart
                .draw_series(DashedLineSeries::new(self.route.iter().map(xy), 8, 5, style))
                .map_err(draw_err)?
                .label("operator route")
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], style));
        }
        if !self.discs.is_empty() {
            let style = DISC.stroke_width(1);
            chart
                .draw_series(self.discs.iter().map(|(c, r)| Circle::new(xy(c), r * px_per_m, style)))
                .map_err(draw_err)?
                .label("robot every k steps")
                .legend(move |(x, y)| Circle::new((x + 8, y), 5, style));
        }
        if !self.path.is_empty() {
            let style = PATH.stroke_width(2);
            chart
                .draw_series(LineSeries::new(self.path.iter().map(xy), style))
                .map_err(draw_err)?
                .label("robot path")
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], style));
        }
        if !self.vectors.is_empty() {
            let style = VECTOR.stroke_width(2);
            let arrows = self.vectors.iter().map(|(p, v)| {
                let tip = p + v;
                let n = v.norm();
                // Arrowhead: two strokes 0.08 m long at ±25° back from the tip.
                let head = if n > 1e-9 { -v / n * 0.08 } else { Vector2::zeros() };
                let l = tip + nalgebra::Rotation2::new(0.45) * head;
                let r = tip + nalgebra::Rotation2::new(-0.45) * head;
                PathElement::new(vec![xy(p), xy(&tip), xy(&l), xy(&tip), xy(&r)], style)
            });
            chart
                .draw_series(arrows)
                .map_err(draw_err)?
                .label("repulsion vector")
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], style));
        }
        Ok(())
    }

    fn draw_markers<DB: DrawingBackend>(
        &self,
        chart: &mut ChartContext<
            '_,
            DB,
            Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
        >,
    ) -> Result<(), PlotError> {
        if !self.collisions.is_empty() {
            let style = RED.stroke_width(2);
            chart
                .draw_series(self.collisions.iter().map(|p| Cross::new(xy(p), 6, style)))
                .map_err(draw_err)?
                .label("contact")
                .legend(move |(x, y)| Cross::new((x + 8, y), 5, style));
        }
        let start = self.path.first().or(self.route.first());
        if let Some(s) = start {
            let style = GREEN.filled();
            chart
                .draw_series(std::iter::once(TriangleMarker::new(xy(s), 8, style)))
                .map_err(draw_err)?
                .label("start")
                .legend(move |(x, y)| TriangleMarker::new((x + 8, y), 5, style));
        }
        if let Some(g) = self.route.last() {
            let style = RED.filled();
            chart
                .draw_series(std::iter::once(Circle::new(xy(g), 6, style)))
                .map_err(draw_err)?
                .label("goal")
                .legend(move |(x, y)| Circle::new((x + 8, y), 5, style));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(n: u32, f: impl Fn(f64) -> [f64; 2]) -> Vec<TimedPair> {
        (0..n)
            .map(|i| f64::from(i) * 0.1)
            .map(|t| TimedPair::new(t, f(t)))
            .collect()
    }

    #[test]
    fn fig19_says_which_panels_were_not_recorded() {
        let plot = Fig19Plot {
            title: "replayed".into(),
            x_m: Vec::new(),
            velocity: ramp(30, |t| [0.1 * t, -0.05]),
            force: ramp(30, |t| [t, 0.0]),
            torque: Vec::new(),
        };
        let svg = plot.to_svg().unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("replayed"));
        assert!(svg.contains("joystick X_m: not recorded"));
        assert!(svg.contains("robot velocity") && !svg.contains("robot velocity: not recorded"));
        assert!(!svg.contains("τ_b"), "no torque, no fourth panel");
    }

    #[test]
    fn fig19_draws_torque_in_a_fourth_panel_of_the_same_height() {
        let three = Fig19Plot {
            x_m: ramp(10, |t| [t, 0.0]),
            ..Fig19Plot::default()
        };
        let four = Fig19Plot {
            torque: ramp(10, |t| [0.0, t]),
            ..three.clone()
        };
        let (svg3, svg4) = (three.to_svg().unwrap(), four.to_svg().unwrap());
        assert!(svg4.contains("rendered torque τ_b"));
        let height = |svg: &str| {
            svg.split("height=\"")
                .nth(1)
                .and_then(|s| s.split('"').next())
                .map(str::to_owned)
        };
        assert_eq!(height(&svg3).as_deref(), Some("760"));
        assert_eq!(height(&svg4).as_deref(), Some("1001"));
    }

    #[test]
    fn axis_ranges_hold_the_values_and_zero() {
        assert_eq!(axis_range([].into_iter(), false), (0.0, 1.0));
        assert_eq!(axis_range([].into_iter(), true).0, 0.0);
        let (lo, hi) = axis_range([2.0, 4.0, f64::NAN].into_iter(), true);
        assert_eq!(lo, 0.0);
        assert!((hi - 4.2).abs() < 1e-12);
        let (lo, hi) = axis_range([-1.0, 1.0].into_iter(), false);
        assert!(lo < -1.0 && hi > 1.0);
    }
}

//! SVG plots of sweeps (metric against delay, one line per condition) and
//! the seed's Fig. 19 (X_m, velocities and F_b against time) of a traced run.

use plotters::element::DashedPathElement;
use plotters::prelude::*;
use sim_robot::plot::{Fig19Plot, PlotError, TimedPair, axis_range};

use super::sim::TraceRow;

/// Line colours, in order.
const COLOURS: [RGBColor; 6] = [
    RGBColor(200, 60, 40),
    RGBColor(230, 150, 20),
    RGBColor(30, 110, 210),
    RGBColor(40, 150, 70),
    RGBColor(140, 60, 170),
    RGBColor(90, 90, 90),
];

fn draw_err<E: std::fmt::Display>(e: E) -> PlotError {
    PlotError::Draw(e.to_string())
}

/// One line of a chart.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// Points, in x order.
    pub points: Vec<(f64, f64)>,
    /// Dashed instead of solid (e.g. the remedy's runs).
    pub dashed: bool,
    /// Index into the palette: a condition keeps its colour, dashed or not.
    pub colour: usize,
}

/// A chart of `series` as an SVG document.
pub fn line_chart(title: &str, x_label: &str, y_label: &str, series: &[Series]) -> Result<String, PlotError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (760, 440)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let (x0, x1) = axis_range(series.iter().flat_map(|s| s.points.iter().map(|p| p.0)), false);
        let (y0, y1) = axis_range(series.iter().flat_map(|s| s.points.iter().map(|p| p.1)), true);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(draw_err)?;
        for s in series {
            let colour = COLOURS[s.colour % COLOURS.len()];
            let style = colour.stroke_width(2);
            let points = s.points.iter().copied().filter(|p| p.1.is_finite());
            let drawn = if s.dashed {
                chart.draw_series(DashedLineSeries::new(points.clone(), 6, 4, style))
            } else {
                chart.draw_series(LineSeries::new(points.clone(), style))
            }
            .map_err(draw_err)?;
            let labelled = drawn.label(s.name.clone());
            if s.dashed {
                labelled.legend(move |(x, y)| {
                    DashedPathElement::new(vec![(x, y), (x + 18, y)], 5, 3, colour.stroke_width(2))
                });
            } else {
                labelled.legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2)));
            }
            chart
                .draw_series(points.map(|p| Circle::new(p, 3, colour.filled())))
                .map_err(draw_err)?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(draw_err)?;
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}

/// The seed's Fig. 19 for one run: X_m, the robot's velocities and F_b
/// against time, one panel each (drawn by [`Fig19Plot`], which replay uses too).
pub fn fig19(title: &str, trace: &[TraceRow]) -> Result<String, PlotError> {
    let pairs = |f: fn(&TraceRow) -> [f64; 2]| trace.iter().map(|r| TimedPair::new(r.t, f(r))).collect();
    Fig19Plot {
        title: title.to_string(),
        x_m: pairs(|r| [r.x_m_x, r.x_m_y]),
        velocity: pairs(|r| [r.u, r.v_lateral]),
        force: pairs(|r| [r.f_b_x, r.f_b_y]),
        torque: Vec::new(),
    }
    .to_svg()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn charts_render_with_every_series_named() {
        let s = vec![
            Series {
                name: "vision".into(),
                points: vec![(0.0, 1.0), (300.0, 3.0)],
                dashed: false,
                colour: 0,
            },
            Series {
                name: "remedy".into(),
                points: vec![(0.0, 1.0), (300.0, f64::NAN)],
                dashed: true,
                colour: 0,
            },
        ];
        let svg = line_chart("collisions", "RTT (ms)", "per run", &s).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("vision") && svg.contains("remedy"));
        let empty = line_chart("nothing", "x", "y", &[]).unwrap();
        assert!(empty.contains("nothing"));
    }

    #[test]
    fn fig19_has_the_three_panels_of_a_trace() {
        let row = |t: f64| TraceRow {
            t,
            x_m_x: t.sin(),
            x_m_y: 0.5,
            u: 0.3,
            v_lateral: -0.1,
            f_b_x: 2.0 * t,
            f_b_y: 0.0,
            tau_x: 0.0,
            tau_y: 0.0,
            x: 0.0,
            y: 0.0,
            clearance: 1.0,
        };
        let trace: Vec<_> = (0..50).map(|i| row(f64::from(i) * 0.1)).collect();
        let svg = fig19("a run", &trace).unwrap();
        for text in [
            "a run",
            "joystick X_m",
            "robot velocity",
            "force feedback F_b",
            "sideways offset·ω",
        ] {
            assert!(svg.contains(text), "{text}");
        }
        assert!(!svg.contains("not recorded") && !svg.contains("τ_b"));
    }
}

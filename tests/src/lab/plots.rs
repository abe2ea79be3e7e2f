//! SVG plots of sweeps (metric against delay, one line per condition) and
//! the seed's Fig. 19 (X_m, velocities and F_b against time).

use plotters::element::DashedPathElement;
use plotters::prelude::*;
use sim_robot::plot::PlotError;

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

fn range(points: impl Iterator<Item = f64>, include_zero: bool) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in points.filter(|v| v.is_finite()) {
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

/// A chart of `series` as an SVG document.
pub fn line_chart(title: &str, x_label: &str, y_label: &str, series: &[Series]) -> Result<String, PlotError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (760, 440)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let (x0, x1) = range(series.iter().flat_map(|s| s.points.iter().map(|p| p.0)), false);
        let (y0, y1) = range(series.iter().flat_map(|s| s.points.iter().map(|p| p.1)), true);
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
/// against time, one panel each.
pub fn fig19(title: &str, trace: &[TraceRow]) -> Result<String, PlotError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (900, 760)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let (head, body) = root.split_vertically(36);
        head.titled(title, ("sans-serif", 20)).map_err(draw_err)?;
        let panels = body.split_evenly((3, 1));
        let t_end = trace.last().map_or(1.0, |r| r.t.max(1e-3));
        type Pick = fn(&TraceRow) -> f64;
        /// Panel title, unit, and its two lines.
        type Panel = (&'static str, &'static str, [(&'static str, Pick); 2]);
        let rows: [Panel; 3] = [
            (
                "joystick X_m",
                "stick",
                [("forward", |r| r.x_m_x), ("left", |r| r.x_m_y)],
            ),
            (
                "robot velocity",
                "m/s",
                [("forward u", |r| r.u), ("sideways offset·ω", |r| r.v_lateral)],
            ),
            (
                "force feedback F_b",
                "N",
                [("forward", |r| r.f_b_x), ("left", |r| r.f_b_y)],
            ),
        ];
        for (panel, (name, unit, lines)) in panels.iter().zip(rows) {
            let (y0, y1) = range(trace.iter().flat_map(|r| lines.iter().map(move |(_, f)| f(r))), true);
            let y0 = y0.min(-y1 * 0.1);
            let mut chart = ChartBuilder::on(panel)
                .caption(name, ("sans-serif", 15))
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(55)
                .build_cartesian_2d(0.0..t_end, y0..y1)
                .map_err(draw_err)?;
            chart
                .configure_mesh()
                .x_desc("t (s)")
                .y_desc(unit)
                .light_line_style(RGBColor(235, 235, 235))
                .draw()
                .map_err(draw_err)?;
            for (i, (label, f)) in lines.iter().enumerate() {
                let colour = COLOURS[i * 2];
                chart
                    .draw_series(LineSeries::new(
                        trace.iter().map(|r| (r.t, f(r))),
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
}

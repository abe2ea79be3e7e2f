//! The trajectory plot renders an SVG with every layer present.

use nalgebra::{Point2, Vector2};
use sim_robot::Shape;
use sim_robot::plot::TrajectoryPlot;

#[test]
fn svg_contains_expected_elements() {
    let route = [Point2::new(0.0, 0.0), Point2::new(5.0, 5.0)];
    let path: Vec<_> = (0..=50).map(|i| Point2::new(i as f64 * 0.1, i as f64 * 0.1)).collect();
    let discs: Vec<_> = path.iter().step_by(10).map(|p| (*p, 0.2)).collect();
    let vectors = [(Point2::new(2.0, 2.6), Vector2::new(0.0, -0.5))];
    let collisions = [Point2::new(3.0, 3.0)];
    let plot = TrajectoryPlot {
        title: "fig11 test".into(),
        shapes: vec![
            Shape::Circle {
                center: Point2::new(2.0, 2.9),
                radius: 0.3,
            },
            Shape::Segment {
                a: Point2::new(0.0, 6.0),
                b: Point2::new(5.0, 6.0),
            },
            Shape::Polygon {
                points: vec![Point2::new(3.0, 0.5), Point2::new(3.5, 0.5), Point2::new(3.5, 1.0)],
            },
        ],
        moving_paths: vec![vec![Point2::new(1.0, 3.0), Point2::new(3.0, 3.0)]],
        ghosts: vec![Shape::Circle {
            center: Point2::new(2.0, 3.0),
            radius: 0.25,
        }],
        route: &route,
        path: &path,
        discs: &discs,
        vectors: &vectors,
        collisions: &collisions,
    };
    let svg = plot.to_svg().expect("renders");
    assert!(svg.starts_with("<svg"), "{}", &svg[..100]);
    assert!(svg.contains("fig11 test"));
    assert!(svg.contains("robot path") && svg.contains("repulsion vector") && svg.contains("goal"));
    assert!(svg.contains("moving obstacle at closest approach"));
    assert!(svg.matches("<circle").count() >= discs.len());
    assert!(svg.matches("<polygon").count() >= 2);
    assert!(svg.matches("<polyline").count() >= 4);
    // Equal aspect: data spans 6.5 × 7.5 m (with margins), so the SVG less
    // the 210 px the legend gets beside a tall scene is taller than wide.
    let w: f64 = attr(&svg, "width");
    let h: f64 = attr(&svg, "height");
    assert!(h > (w - 210.0) * 0.9, "{w} x {h}");
    assert!(w > h, "the legend is beside the scene, not over it: {w} x {h}");
}

fn attr(svg: &str, name: &str) -> f64 {
    let key = format!("{name}=\"");
    let start = svg.find(&key).expect("attribute") + key.len();
    let end = start + svg[start..].find('"').expect("closing quote");
    svg[start..end].parse().expect("number")
}

#[test]
fn empty_plot_still_renders() {
    let plot = TrajectoryPlot {
        title: String::new(),
        shapes: vec![],
        moving_paths: vec![],
        ghosts: vec![],
        route: &[],
        path: &[],
        discs: &[],
        vectors: &[],
        collisions: &[],
    };
    assert!(plot.to_svg().expect("renders").contains("</svg>"));
}

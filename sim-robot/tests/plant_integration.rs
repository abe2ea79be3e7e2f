//! Differential-drive plant: exact integration, eq 6–7 and seeded noise.

use nalgebra::{Isometry2, Vector2};
use sim_robot::plant::{DiffDrive, PlantConfig};

fn close(a: &Isometry2<f64>, b: &Isometry2<f64>, tol: f64) -> bool {
    (a.translation.vector - b.translation.vector).norm() < tol && (a.rotation.angle() - b.rotation.angle()).abs() < tol
}

fn start() -> Isometry2<f64> {
    Isometry2::new(Vector2::new(1.0, -2.0), 0.3)
}

#[test]
fn one_arc_step_equals_many_small_steps() {
    let mut one = DiffDrive::new(PlantConfig::default(), start(), 0);
    let mut many = DiffDrive::new(PlantConfig::default(), start(), 0);
    let (vr, vl) = (0.35, 0.15);
    one.step(vr, vl, 2.0);
    for _ in 0..2000 {
        many.step(vr, vl, 1e-3);
    }
    assert!(
        close(&one.pose(), &many.pose(), 1e-9),
        "{} vs {}",
        one.pose(),
        many.pose()
    );
    let (u, w) = one.velocity();
    assert!((u - 0.25).abs() < 1e-12 && (w - 0.2 / 0.35).abs() < 1e-12);
}

#[test]
fn quarter_circle_by_hand() {
    // u = 0.2, ω = 0.5: radius 0.4; after π s the heading has turned π/2.
    let mut d = DiffDrive::new(PlantConfig::default(), Isometry2::identity(), 0);
    let (vr, vl) = d.twist_to_wheel_speeds(0.2, 0.5);
    d.step(vr, vl, std::f64::consts::PI);
    let p = d.pose();
    assert!((p.translation.x - 0.4).abs() < 1e-12);
    assert!((p.translation.y - 0.4).abs() < 1e-12);
    assert!((p.rotation.angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
}

#[test]
fn straight_line_and_near_straight_limit() {
    let mut d = DiffDrive::new(PlantConfig::default(), Isometry2::new(Vector2::zeros(), 0.5), 0);
    d.step(0.2, 0.2, 3.0);
    let p = d.pose();
    assert!((p.translation.x - 0.6 * 0.5f64.cos()).abs() < 1e-15);
    assert!((p.translation.y - 0.6 * 0.5f64.sin()).abs() < 1e-15);
    // A tiny ω is continuous with the straight line (no 0/0 blow-up).
    let mut e = DiffDrive::new(PlantConfig::default(), Isometry2::new(Vector2::zeros(), 0.5), 0);
    e.step(0.2 + 1e-12, 0.2, 3.0);
    assert!(close(&d.pose(), &e.pose(), 1e-10));
}

#[test]
fn turning_in_place() {
    let mut d = DiffDrive::new(PlantConfig::default(), start(), 0);
    d.step(0.1, -0.1, 1.5);
    let p = d.pose();
    assert!((p.translation.vector - start().translation.vector).norm() < 1e-15);
    assert!((p.rotation.angle() - (0.3 + 0.2 / 0.35 * 1.5)).abs() < 1e-12);
}

#[test]
fn wheel_speeds_and_twist_by_hand() {
    let d = DiffDrive::new(PlantConfig::default(), Isometry2::identity(), 0);
    let (u, w) = d.wheel_speeds_to_twist(0.3, 0.1);
    assert!((u - 0.2).abs() < 1e-15);
    assert!((w - 0.2 / 0.35).abs() < 1e-15);
    let (vr, vl) = d.twist_to_wheel_speeds(u, w);
    assert!((vr - 0.3).abs() < 1e-15 && (vl - 0.1).abs() < 1e-15);
}

#[test]
fn invalid_input_is_ignored() {
    let mut d = DiffDrive::new(PlantConfig::default(), start(), 0);
    d.step(f64::NAN, 0.1, 0.1);
    d.step(0.1, 0.1, -1.0);
    assert_eq!(d.pose(), start());
    assert_eq!(d.velocity(), (0.0, 0.0));
}

fn run(config: PlantConfig, seed: u64) -> (Isometry2<f64>, Isometry2<f64>) {
    let mut d = DiffDrive::new(config, Isometry2::identity(), seed);
    for i in 0..500 {
        let turn = if i % 100 < 50 { 0.05 } else { -0.05 };
        d.step(0.15 + turn, 0.15 - turn, 0.05);
    }
    (d.pose(), d.odometry())
}

#[test]
fn slip_and_encoder_noise_are_seeded() {
    let noisy = PlantConfig {
        slip_sd: 0.05,
        encoder_noise_sd: 0.02,
        ..PlantConfig::default()
    };
    assert_eq!(run(noisy.clone(), 1), run(noisy.clone(), 1));
    assert_ne!(run(noisy.clone(), 1), run(noisy, 2));
    // Without noise, truth and odometry agree exactly.
    let (pose, odom) = run(PlantConfig::default(), 1);
    assert_eq!(pose, odom);
    // Slip moves the truth but the encoders (which see wheel rotation) do not.
    let slip = PlantConfig {
        slip_sd: 0.05,
        ..PlantConfig::default()
    };
    let (pose_s, odom_s) = run(slip, 1);
    assert_eq!(odom_s, odom);
    assert_ne!(pose_s, pose);
    // Encoder noise affects only the odometry.
    let enc = PlantConfig {
        encoder_noise_sd: 0.05,
        ..PlantConfig::default()
    };
    let (pose_e, odom_e) = run(enc, 1);
    assert_eq!(pose_e, pose);
    assert_ne!(odom_e, odom);
}

//! Properties of the control core over arbitrary input: whatever the sonar
//! reports (NaN, infinities, negative or absurd ranges, short scans), with
//! any DAP period, and whatever the planner asks, nothing panics, every
//! force is finite, the servo stays inside its limits, and a cycle that
//! refused its input never speeds the robot up. Protects "bad input never
//! panics and never moves the robot".

use nalgebra::{Isometry2, Vector2};
use proptest::prelude::*;
use robot_daemon::core::avoidance::{METHODS, by_name};
use robot_daemon::core::dap::{Dap, DapInput, OperatorCommand};
use robot_daemon::core::impedance::VirtualDynamics;
use robot_daemon::core::profile::Profile;
use robot_daemon::core::servo::Servo;
use robot_daemon::core::sonar::SonarLayout;

/// Any f64 at all, with the awkward ones common.
fn any_range() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(0.0),
        Just(10.7),
        -1.0..12.0f64,
        any::<f64>(),
    ]
}

fn finite(v: Vector2<f64>) -> bool {
    v.iter().all(|c| c.is_finite())
}

proptest! {
    #[test]
    fn the_dap_and_servo_stay_finite_and_limited_on_any_scan(
        method in 0..METHODS.len(),
        profile in prop_oneof![Just(Profile::paper()), Just(Profile::fast())],
        scans in prop::collection::vec(prop::collection::vec(any_range(), 0..20), 1..6),
        x in -10.0..10.0f64, y in -10.0..10.0f64, heading in -7.0..7.0f64,
        v_d in (-2.0..2.0f64, -2.0..2.0f64),
        dt in prop_oneof![4 => 1e-4..1.0f64, 1 => Just(0.0), 1 => Just(-0.25), 1 => Just(f64::NAN), 1 => Just(f64::INFINITY)],
    ) {
        let mut dap = Dap::new(by_name(METHODS[method]).expect("listed"), profile.gains, SonarLayout::default());
        let mut servo = Servo::new(profile.limits, profile.control_offset_m, 0.35);
        let l = profile.limits;
        for ranges in &scans {
            let out = dap.step(&DapInput {
                pose: Isometry2::new(Vector2::new(x, y), heading),
                velocity: servo.velocity(),
                command: OperatorCommand { x_d: Vector2::new(v_d.0, v_d.1) * dt, v_d: Vector2::new(v_d.0, v_d.1) },
                ranges,
                dt,
            });
            prop_assert!(finite(out.feedback_force), "F_b {}", out.feedback_force);
            prop_assert!(finite(out.dynamics.drive) && out.dynamics.damping.is_finite());
            prop_assert!(out.dynamics.damping >= 0.0);
            let before = servo.last().u.abs();
            let c = servo.step(&out.dynamics, heading, profile.servo_period_s);
            if out.fault.is_some() {
                prop_assert!(c.u.abs() <= before + 1e-12, "a refused cycle sped the robot up: {:?}", out.fault);
            }
            prop_assert!(c.u.abs() <= l.max_speed_mps + 1e-9);
            prop_assert!(c.omega.abs() <= l.max_turn_rate_rps + 1e-9);
            prop_assert!(c.v_right.abs() <= l.max_wheel_speed_mps + 1e-9);
            prop_assert!(c.v_left.abs() <= l.max_wheel_speed_mps + 1e-9);
        }
    }

    #[test]
    fn the_servo_never_exceeds_its_limits_whatever_it_is_asked(
        drive in (any::<f64>(), any::<f64>()),
        damping in prop_oneof![Just(0.0), 0.0..1e6f64, any::<f64>()],
        heading in prop_oneof![Just(f64::NAN), any::<f64>()],
        dt in prop_oneof![Just(0.0), Just(-0.01), Just(f64::NAN), 1e-4..1.0f64],
        steps in 1..50usize,
    ) {
        let p = Profile::fast();
        let l = p.limits;
        let mut servo = Servo::new(l, p.control_offset_m, 0.35);
        let dynamics = VirtualDynamics { drive: Vector2::new(drive.0, drive.1), damping, mass: p.gains.m_s };
        let mut last_u = 0.0;
        for _ in 0..steps {
            let c = servo.step(&dynamics, heading, dt);
            prop_assert!(c.u.is_finite() && c.omega.is_finite());
            prop_assert!(c.u.abs() <= l.max_speed_mps + 1e-9);
            prop_assert!(c.omega.abs() <= l.max_turn_rate_rps + 1e-9);
            prop_assert!(c.v_right.abs() <= l.max_wheel_speed_mps + 1e-9);
            let period = if dt.is_finite() && dt > 0.0 { dt } else { 0.0 };
            prop_assert!((c.u - last_u).abs() <= l.max_accel_mps2 * period + 1e-9, "acceleration limit");
            last_u = c.u;
        }
    }
}

//! The global path planner, eq 1–2, run every T3.

use nalgebra::Vector2;

/// Scaling of eq 1–2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GppGains {
    /// K_m: stick displacement (−1…1 per axis) to velocity (m/s per unit).
    pub k_m: f64,
    /// K_v: scaling of the look-ahead in eq 2.
    pub k_v: f64,
    /// T3, the GPP period (s).
    pub period_s: f64,
}

/// What the GPP sends for one stick position, robot frame (x along the heading).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// X_d, the look-ahead displacement (m).
    pub x_d: Vector2<f64>,
    /// V_d, the desired velocity (m/s).
    pub v_d: Vector2<f64>,
}

/// Eq 1: V_d = K_m X_m. Eq 2: X_d = ∫₀^T3 K_v V_d dt = K_v V_d T3, since V_d
/// is held over one GPP period.
pub fn setpoint(gains: &GppGains, x_m: Vector2<f64>) -> Setpoint {
    let v_d = gains.k_m * x_m;
    Setpoint {
        x_d: gains.k_v * v_d * gains.period_s,
        v_d,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq1_2_hand_numbers() {
        // The seed's system: full stick is 0.15 m/s, T3 = 250 ms.
        let g = GppGains {
            k_m: 0.15,
            k_v: 1.0,
            period_s: 0.25,
        };
        let s = setpoint(&g, Vector2::new(1.0, -0.5));
        assert!((s.v_d - Vector2::new(0.15, -0.075)).norm() < 1e-12);
        assert!((s.x_d - Vector2::new(0.0375, -0.01875)).norm() < 1e-12);
    }
}

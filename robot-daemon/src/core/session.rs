//! Who may drive, and which commands are fit to apply: the lease, the
//! command gate (finite, in range, fresh, in order) and the watchdog. Pure:
//! times are seconds on the robot's clock, passed in.

use teleop_protocol::operator_to_robot::Command;

/// Names one connection in logs and on the wire.
pub type SessionId = u64;

/// The controller lease: one session drives at a time.
#[derive(Debug, Clone, Default)]
pub struct Lease {
    holder: Option<(SessionId, String)>,
}

impl Lease {
    /// Gives the lease to `session` unless another holds it; returns the
    /// holder's name if so.
    pub fn acquire(&mut self, session: SessionId, name: &str) -> Result<(), String> {
        match &self.holder {
            Some((id, holder)) if *id != session => Err(holder.clone()),
            _ => {
                self.holder = Some((session, name.to_owned()));
                Ok(())
            }
        }
    }

    /// Frees the lease if `session` holds it; true if it did.
    pub fn release(&mut self, session: SessionId) -> bool {
        if self.holds(session) {
            self.holder = None;
            true
        } else {
            false
        }
    }

    /// Whether `session` holds the lease.
    pub fn holds(&self, session: SessionId) -> bool {
        matches!(&self.holder, Some((id, _)) if *id == session)
    }

    /// Whether anyone holds it.
    pub fn is_held(&self) -> bool {
        self.holder.is_some()
    }
}

/// Why a command was not applied.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Rejection {
    /// A field is NaN or infinite.
    #[error("command {seq}: `{field}` is not finite")]
    NotFinite {
        /// The command's seq.
        seq: u64,
        /// Which field.
        field: &'static str,
    },
    /// A field is beyond anything the operator station sends.
    #[error("command {seq}: |{field}| = {value} is over the bound {bound}")]
    OutOfRange {
        /// The command's seq.
        seq: u64,
        /// Which field.
        field: &'static str,
        /// Its magnitude.
        value: f64,
        /// The bound.
        bound: f64,
    },
    /// Not newer than a command already applied (duplicated or reordered).
    #[error("command {seq} is not newer than {newest}, already applied")]
    OutOfOrder {
        /// The command's seq.
        seq: u64,
        /// The newest applied.
        newest: u64,
    },
    /// Delayed in the network more than the gate allows.
    #[error("command {seq} is {age_s:.3} s late")]
    Stale {
        /// The command's seq.
        seq: u64,
        /// How late (s).
        age_s: f64,
    },
    /// Sent by a session that does not hold the lease.
    #[error("command {seq} from a session that is not the controller")]
    NotController {
        /// The command's seq.
        seq: u64,
    },
}

/// Bounds a command must be within, from the robot's limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandBounds {
    /// Largest |V_d| (m/s). The GPP maps a full diagonal stick to √2 times
    /// the top speed; anything beyond twice it is no operator's request.
    pub max_v_d: f64,
    /// Largest |X_d| (m).
    pub max_x_d: f64,
    /// Largest lateness before a command is stale (s).
    pub max_age_s: f64,
}

/// How fast the two clocks may drift apart (s/s): crystal clocks are within
/// 100 ppm; five times that keeps the estimate honest.
const CLOCK_DRIFT: f64 = 500e-6;

/// Decides which commands from the controller are applied.
///
/// Lateness is measured without synchronised clocks: the gate keeps the
/// smallest (arrival − send) offset seen, the fastest trip the path has
/// offered, and counts each command's lateness beyond it. The floor rises at
/// 500 ppm so that clock drift is not mistaken for delay.
#[derive(Debug, Clone)]
pub struct CommandGate {
    bounds: CommandBounds,
    newest: Option<u64>,
    floor: Option<(f64, f64)>,
}

impl CommandGate {
    /// A gate with no history.
    pub fn new(bounds: CommandBounds) -> Self {
        CommandGate {
            bounds,
            newest: None,
            floor: None,
        }
    }

    /// Forgets the session's history (a new controller).
    pub fn reset(&mut self) {
        self.newest = None;
        self.floor = None;
    }

    /// Checks `command`, which arrived at `arrived_s` on the robot's clock.
    /// An accepted command becomes the newest.
    pub fn admit(&mut self, command: &Command, arrived_s: f64) -> Result<(), Rejection> {
        let seq = command.seq;
        for (field, v) in [("x_d", command.x_d), ("v_d", command.v_d)] {
            if !v.iter().all(|c| c.is_finite()) {
                return Err(Rejection::NotFinite { seq, field });
            }
        }
        for (field, v, bound) in [
            ("x_d", command.x_d, self.bounds.max_x_d),
            ("v_d", command.v_d, self.bounds.max_v_d),
        ] {
            let value = v[0].hypot(v[1]);
            if value > bound {
                return Err(Rejection::OutOfRange {
                    seq,
                    field,
                    value,
                    bound,
                });
            }
        }
        if let Some(newest) = self.newest
            && seq <= newest
        {
            return Err(Rejection::OutOfOrder { seq, newest });
        }
        let offset = arrived_s - command.sent_at_us as f64 * 1e-6;
        let floor = match self.floor {
            Some((floor, at)) => (floor + CLOCK_DRIFT * (arrived_s - at).max(0.0)).min(offset),
            None => offset,
        };
        self.floor = Some((floor, arrived_s));
        let age_s = offset - floor;
        if age_s > self.bounds.max_age_s {
            return Err(Rejection::Stale { seq, age_s });
        }
        self.newest = Some(seq);
        Ok(())
    }
}

/// Trips when no valid command came for `timeout_s`.
#[derive(Debug, Clone, Copy)]
pub struct Watchdog {
    timeout_s: f64,
    last_s: Option<f64>,
}

impl Watchdog {
    /// A tripped watchdog: nothing moves before the first command.
    pub fn new(timeout_s: f64) -> Self {
        Watchdog {
            timeout_s,
            last_s: None,
        }
    }

    /// A valid command arrived at `now_s`.
    pub fn feed(&mut self, now_s: f64) {
        self.last_s = Some(now_s);
    }

    /// Trips it at once (the controller left).
    pub fn trip(&mut self) {
        self.last_s = None;
    }

    /// Whether it has tripped at `now_s`.
    pub fn tripped(&self, now_s: f64) -> bool {
        self.last_s.is_none_or(|last| now_s - last > self.timeout_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bounds() -> CommandBounds {
        CommandBounds {
            max_v_d: 2.4,
            max_x_d: 1.0,
            max_age_s: 0.2,
        }
    }

    fn cmd(seq: u64, sent_s: f64) -> Command {
        Command {
            seq,
            sent_at_us: (sent_s * 1e6) as u64,
            x_d: [0.05, 0.0],
            v_d: [1.0, 0.0],
            enable: true,
        }
    }

    #[test]
    fn lease_is_exclusive_until_released() {
        let mut l = Lease::default();
        assert_eq!(l.acquire(1, "alice"), Ok(()));
        assert_eq!(l.acquire(2, "bob"), Err("alice".to_string()));
        assert!(!l.release(2));
        assert!(l.release(1));
        assert_eq!(l.acquire(2, "bob"), Ok(()));
        assert!(l.holds(2) && !l.holds(1));
    }

    #[test]
    fn gate_refuses_non_finite_and_out_of_range() {
        let mut g = CommandGate::new(bounds());
        let mut c = cmd(1, 0.0);
        c.v_d[1] = f64::NAN;
        assert_eq!(g.admit(&c, 10.0), Err(Rejection::NotFinite { seq: 1, field: "v_d" }));
        c.v_d = [3.0, 0.0];
        assert!(matches!(
            g.admit(&c, 10.0),
            Err(Rejection::OutOfRange { field: "v_d", .. })
        ));
        c.v_d = [1.0, 0.0];
        c.x_d = [f64::INFINITY, 0.0];
        assert!(matches!(
            g.admit(&c, 10.0),
            Err(Rejection::NotFinite { field: "x_d", .. })
        ));
        // A refused command does not count as the newest.
        assert_eq!(g.admit(&cmd(1, 0.0), 10.0), Ok(()));
    }

    #[test]
    fn gate_drops_duplicates_and_reordered() {
        let mut g = CommandGate::new(bounds());
        assert_eq!(g.admit(&cmd(5, 0.0), 10.0), Ok(()));
        assert_eq!(
            g.admit(&cmd(5, 0.0), 10.01),
            Err(Rejection::OutOfOrder { seq: 5, newest: 5 })
        );
        assert_eq!(
            g.admit(&cmd(4, 0.0), 10.01),
            Err(Rejection::OutOfOrder { seq: 4, newest: 5 })
        );
        assert_eq!(g.admit(&cmd(7, 0.1), 10.1), Ok(()));
    }

    #[test]
    fn gate_drops_commands_later_than_the_fastest_trip_by_more_than_max_age() {
        let mut g = CommandGate::new(bounds());
        // Clocks 100 s apart; the first trip takes 10 ms.
        assert_eq!(g.admit(&cmd(1, 0.0), 100.01), Ok(()));
        // 150 ms later than the fastest: fine.
        assert_eq!(g.admit(&cmd(2, 0.05), 100.21), Ok(()));
        // 300 ms later: stale.
        assert!(matches!(
            g.admit(&cmd(3, 0.1), 100.41),
            Err(Rejection::Stale { seq: 3, .. })
        ));
        // A faster trip lowers the floor.
        assert_eq!(g.admit(&cmd(4, 0.5), 100.505), Ok(()));
    }

    #[test]
    fn gate_floor_follows_slow_clock_drift() {
        let mut g = CommandGate::new(bounds());
        // The operator's clock runs 200 ppm slow: after 1000 s of commands
        // every 50 ms the offset has grown 0.2 s, and no command is stale.
        let mut t = 0.0;
        for seq in 0..20_000 {
            let arrived = t * (1.0 + 200e-6) + 0.01;
            assert_eq!(g.admit(&cmd(seq, t), arrived), Ok(()), "seq {seq}");
            t += 0.05;
        }
    }

    #[test]
    fn watchdog_starts_tripped_and_trips_after_the_timeout() {
        let mut w = Watchdog::new(0.2);
        assert!(w.tripped(0.0));
        w.feed(1.0);
        assert!(!w.tripped(1.2));
        assert!(w.tripped(1.2001));
        w.feed(2.0);
        w.trip();
        assert!(w.tripped(2.0));
    }
}

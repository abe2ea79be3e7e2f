//! The bus watchdog: which of the base's modules have gone silent, which
//! say they are in fault, and what the bus itself reported. Pure: it is
//! told what was read and when, and asked what is wrong at a given time.
//!
//! **Silence.** Each module is judged by its own data frames (a heartbeat
//! alone does not keep a module alive: firmware whose sensor loop hangs may
//! still send it): the drive by ENCODERS only (its 10 Hz DRIVE_STATUS
//! cannot vouch for a 50 ms limit: with the encoders gone it would clear
//! the fault every 100 ms, and the odometry would be frozen meanwhile), the
//! IMU by GYRO only (its COMPASS is 10 Hz too), the sonar by SONAR_BANK and
//! SONAR_SCAN_DONE,
//! the bumpers by BUMPERS. Only frames that decode count: a module sending
//! nothing but malformed frames is silent. A module is silent once its
//! newest frame is older than its limit ([`ModuleLimits`]); one never
//! heard, once the limit has passed since the watchdog was first asked.
//! Silence clears when the module is heard again.
//!
//! **Events.** A bus error (bus-off, error-passive or warning, no ack,
//! overflow, a failed send, a closed interface), an impossible encoder
//! jump, drive commands from another node and a drive that stopped by its
//! own command watchdog are events, not states: each is a
//! fault from when it happens until both [`ModuleLimits::error_hold_s`] has
//! passed *and* every module has been heard since. So a bus-off holds the
//! robot until the bus carries every module's traffic again, and a bus that
//! keeps reporting errors keeps it stopped.
//!
//! **Module states.** A DRIVE_STATUS in fault (state 4 or any fault bit),
//! or a heartbeat other than operational, is a fault of that module until
//! it reports otherwise.

use crate::core::fault::{BaseFault, BaseModule};

/// How long each module may be silent, and how long an event holds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModuleLimits {
    /// The drive (ENCODERS at 100 Hz): 50 ms is five frames lost in a row,
    /// and less than the drive's own 100 ms command watchdog, so the daemon
    /// knows before the base stops by itself.
    pub drive_s: f64,
    /// The IMU (GYRO at 100 Hz): 50 ms, five frames.
    pub imu_s: f64,
    /// The sonar (one scan every T2): three scan periods.
    pub sonar_s: f64,
    /// The bumpers (10 Hz and on change): 300 ms, three frames.
    pub bumper_s: f64,
    /// An event (bus error, encoder jump, another master) is a fault for
    /// at least this long (s).
    pub error_hold_s: f64,
}

impl ModuleLimits {
    /// The limits above for a sonar scanning every `scan_period_s`, with
    /// events held for 0.5 s.
    pub fn for_scan_period(scan_period_s: f64) -> ModuleLimits {
        ModuleLimits {
            drive_s: 0.05,
            imu_s: 0.05,
            sonar_s: 3.0 * scan_period_s,
            bumper_s: 0.3,
            error_hold_s: 0.5,
        }
    }

    /// The silence limit of `module` (s).
    pub fn limit(&self, module: BaseModule) -> f64 {
        match module {
            BaseModule::Drive => self.drive_s,
            BaseModule::Imu => self.imu_s,
            BaseModule::Sonar => self.sonar_s,
            BaseModule::Bumper => self.bumper_s,
        }
    }
}

/// What the watchdog has counted since it started.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct WatchdogCounts {
    /// Times a module went silent, per module ([`BaseModule::ALL`] order).
    pub silences: [u64; 4],
    /// Times a module started reporting a fault, per module.
    pub module_faults: [u64; 4],
    /// Bus error events.
    pub bus_errors: u64,
    /// Of which bus-off.
    pub bus_off: u64,
    /// Encoder jumps refused.
    pub encoder_jumps: u64,
    /// Drive commands seen from another node.
    pub other_master: u64,
}

/// The watchdog.
#[derive(Debug, Clone)]
pub struct BusWatchdog {
    limits: ModuleLimits,
    started_s: Option<f64>,
    /// Per module: when and at which event number it was last heard.
    heard: [Option<(f64, u64)>; 4],
    silent: [bool; 4],
    in_fault: [bool; 4],
    /// Active events: the fault, when and at which event number.
    events: Vec<(BaseFault, f64, u64)>,
    event_no: u64,
    counts: WatchdogCounts,
}

impl BusWatchdog {
    /// A watchdog with these limits; its clock starts at the first call.
    pub fn new(limits: ModuleLimits) -> BusWatchdog {
        BusWatchdog {
            limits,
            started_s: None,
            heard: [None; 4],
            silent: [false; 4],
            in_fault: [false; 4],
            events: Vec::new(),
            event_no: 0,
            counts: WatchdogCounts::default(),
        }
    }

    /// The limits.
    pub fn limits(&self) -> &ModuleLimits {
        &self.limits
    }

    /// A data frame from `module` was read at `now_s`.
    pub fn heard(&mut self, module: BaseModule, now_s: f64) {
        self.started_s.get_or_insert(now_s);
        self.event_no += 1;
        let i = index(module);
        self.heard[i] = Some((now_s, self.event_no));
        self.silent[i] = false;
    }

    /// Whether `module` was silent at the last [`BusWatchdog::faults`] and
    /// has not been heard since: the next frame from it is its first after
    /// a silence. Judged by `faults` (after each drain), not by the gap
    /// between read times, so frames that merely waited in the queue
    /// through a late servo period do not count as a silence.
    pub fn is_silent(&self, module: BaseModule) -> bool {
        self.silent[index(module)]
    }

    /// `module` reports whether it is well (its status or heartbeat).
    pub fn module_ok(&mut self, module: BaseModule, ok: bool) {
        let i = index(module);
        if !ok && !self.in_fault[i] {
            self.counts.module_faults[i] += 1;
        }
        self.in_fault[i] = !ok;
    }

    /// An event fault at `now_s`: a bus error, an encoder jump, another
    /// master. Anything else is refused (it is a state, not an event) and
    /// ignored.
    pub fn event(&mut self, fault: BaseFault, now_s: f64) {
        self.started_s.get_or_insert(now_s);
        match fault {
            BaseFault::Bus(b) => {
                self.counts.bus_errors += 1;
                if b == crate::core::fault::BusFault::BusOff {
                    self.counts.bus_off += 1;
                }
            }
            BaseFault::EncoderJump => self.counts.encoder_jumps += 1,
            BaseFault::OtherMaster => self.counts.other_master += 1,
            // Raised by every status frame that reports it; the backend
            // counts the stops themselves (`drive_watchdog_stops`).
            BaseFault::DriveSelfStopped => {}
            BaseFault::Silent(_) | BaseFault::ModuleFault(_) => return,
        }
        self.event_no += 1;
        let n = self.event_no;
        match self.events.iter_mut().find(|(f, _, _)| *f == fault) {
            Some(e) => *e = (fault, now_s, n),
            None => self.events.push((fault, now_s, n)),
        }
    }

    /// Every fault active at `now_s`, most important first: bus events,
    /// modules in fault, silent modules, then the other events. Counts the
    /// onsets of silence.
    pub fn faults(&mut self, now_s: f64) -> Vec<BaseFault> {
        let started = *self.started_s.get_or_insert(now_s);
        let heard = self.heard;
        let hold = self.limits.error_hold_s;
        self.events.retain(|&(_, at, n)| {
            let everyone_since = heard.iter().all(|h| h.is_some_and(|(_, m)| m > n));
            now_s - at < hold || !everyone_since
        });
        let mut out: Vec<BaseFault> = self
            .events
            .iter()
            .filter(|(f, _, _)| matches!(f, BaseFault::Bus(_)))
            .map(|e| e.0)
            .collect();
        for m in BaseModule::ALL {
            if self.in_fault[index(m)] {
                out.push(BaseFault::ModuleFault(m));
            }
        }
        for m in BaseModule::ALL {
            let i = index(m);
            let since = self.heard[i].map_or(started, |(t, _)| t);
            let silent = now_s - since > self.limits.limit(m);
            if silent && !self.silent[i] {
                self.counts.silences[i] += 1;
            }
            self.silent[i] = silent;
            if silent {
                out.push(BaseFault::Silent(m));
            }
        }
        out.extend(
            self.events
                .iter()
                .filter(|(f, _, _)| !matches!(f, BaseFault::Bus(_)))
                .map(|e| e.0),
        );
        out
    }

    /// What it has counted.
    pub fn counts(&self) -> WatchdogCounts {
        self.counts
    }
}

fn index(module: BaseModule) -> usize {
    module.index()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::fault::BusFault;

    fn limits() -> ModuleLimits {
        ModuleLimits::for_scan_period(0.05)
    }

    fn hear_all(w: &mut BusWatchdog, t: f64) {
        for m in BaseModule::ALL {
            w.heard(m, t);
        }
    }

    #[test]
    fn each_module_goes_silent_after_its_own_limit() {
        let mut w = BusWatchdog::new(limits());
        hear_all(&mut w, 0.0);
        assert!(w.faults(0.05).is_empty());
        // Drive and IMU at 50 ms, sonar at 150 ms, bumpers at 300 ms.
        assert_eq!(
            w.faults(0.051),
            [BaseFault::Silent(BaseModule::Drive), BaseFault::Silent(BaseModule::Imu)]
        );
        w.heard(BaseModule::Drive, 0.12);
        w.heard(BaseModule::Imu, 0.12);
        assert_eq!(w.faults(0.151), [BaseFault::Silent(BaseModule::Sonar)]);
        w.heard(BaseModule::Drive, 0.3);
        w.heard(BaseModule::Imu, 0.3);
        w.heard(BaseModule::Sonar, 0.3);
        assert_eq!(w.faults(0.301), [BaseFault::Silent(BaseModule::Bumper)]);
        w.heard(BaseModule::Bumper, 0.302);
        assert!(w.faults(0.31).is_empty());
        assert_eq!(w.counts().silences, [1, 1, 1, 1]);
    }

    #[test]
    fn a_module_never_heard_is_silent_once_its_limit_has_passed() {
        let mut w = BusWatchdog::new(limits());
        assert!(w.faults(10.0).is_empty());
        assert_eq!(w.faults(10.04), []);
        w.heard(BaseModule::Drive, 10.3);
        w.heard(BaseModule::Imu, 10.3);
        w.heard(BaseModule::Sonar, 10.3);
        assert_eq!(w.faults(10.31), [BaseFault::Silent(BaseModule::Bumper)]);
    }

    #[test]
    fn a_bus_error_holds_until_its_time_is_up_and_everyone_is_heard_again() {
        let mut w = BusWatchdog::new(limits());
        hear_all(&mut w, 0.0);
        w.event(BaseFault::Bus(BusFault::BusOff), 0.01);
        assert_eq!(w.faults(0.01), [BaseFault::Bus(BusFault::BusOff)]);
        // Frames read before the error do not clear it, however long ago.
        let mut t = 0.01;
        while t < 0.6 {
            t += 0.01;
            for m in [BaseModule::Drive, BaseModule::Imu, BaseModule::Sonar] {
                w.heard(m, t);
            }
            assert!(w.faults(t).contains(&BaseFault::Bus(BusFault::BusOff)), "at {t}");
        }
        w.heard(BaseModule::Bumper, t);
        assert!(w.faults(t).is_empty(), "{:?}", w.faults(t));
        // Everyone heard at once: the hold time still applies.
        w.event(BaseFault::Bus(BusFault::ErrorWarning), 1.0);
        hear_all(&mut w, 1.48);
        assert_eq!(w.faults(1.49), [BaseFault::Bus(BusFault::ErrorWarning)]);
        hear_all(&mut w, 1.5);
        assert!(w.faults(1.5).is_empty());
        let c = w.counts();
        assert_eq!((c.bus_errors, c.bus_off), (2, 1));
    }

    #[test]
    fn module_states_and_other_events_are_reported_in_order() {
        let mut w = BusWatchdog::new(limits());
        hear_all(&mut w, 0.0);
        w.module_ok(BaseModule::Drive, false);
        w.module_ok(BaseModule::Drive, false);
        w.event(BaseFault::EncoderJump, 0.0);
        w.event(BaseFault::Bus(BusFault::NoAck), 0.0);
        // A state is not an event.
        w.event(BaseFault::Silent(BaseModule::Sonar), 0.0);
        assert_eq!(
            w.faults(0.01),
            [
                BaseFault::Bus(BusFault::NoAck),
                BaseFault::ModuleFault(BaseModule::Drive),
                BaseFault::EncoderJump,
            ]
        );
        w.module_ok(BaseModule::Drive, true);
        hear_all(&mut w, 0.5);
        assert!(w.faults(0.5).is_empty());
        assert_eq!(w.counts().module_faults, [1, 0, 0, 0]);
        assert_eq!(w.counts().encoder_jumps, 1);
    }
}

//! Sonar scans from the sonar module's frames: four SONAR_BANK frames of
//! four ranges each, then a SONAR_SCAN_DONE. Pure: frames and their read
//! time in, a [`Scan`] out.
//!
//! A scan is accepted only if all four banks arrived since the previous
//! DONE (the frame map's rule); otherwise it is counted as incomplete and
//! dropped, and the next DONE starts afresh. A bank that arrives twice
//! before a DONE keeps the later ranges. Ranges are in millimetres on the
//! wire; "no echo within range" (`0xFFFF`) becomes the layout's
//! `max_range_m`, which is what the simulator reports for no echo and what
//! [`crate::core::sonar::SonarLayout::echo`] reads as nothing heard. Other
//! readings are passed on as they are, even beyond the layout's range: the
//! layout decides what is an echo.

use crate::core::supervisor::Scan;

/// Banks per scan.
pub const BANKS: usize = 4;
/// Ranges per bank.
pub const PER_BANK: usize = 4;
/// Ranges per scan: the frame map carries a 16-transducer ring.
pub const RANGES: usize = BANKS * PER_BANK;
/// "No echo within range" on the wire.
pub const NO_ECHO_MM: u16 = 0xFFFF;

/// A scan that was not accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ScanError {
    /// A DONE arrived before all four banks.
    #[error("sonar scan {seq} incomplete: banks {missing:?} missing (bit k = bank k)")]
    Incomplete {
        /// The DONE's sequence number.
        seq: u16,
        /// Bit k set: bank k did not arrive.
        missing: u8,
    },
    /// A bank number outside 0..4 (the codec should not let one through).
    #[error("sonar bank {0} does not exist (0..4)")]
    NoSuchBank(u8),
}

/// Collects banks into scans.
#[derive(Debug, Clone)]
pub struct ScanAssembler {
    max_range_m: f64,
    ranges_mm: [u16; RANGES],
    arrived: u8,
    accepted: u64,
    incomplete: u64,
    last_seq: Option<u16>,
}

impl ScanAssembler {
    /// An assembler whose "no echo" reads as `max_range_m`.
    pub fn new(max_range_m: f64) -> ScanAssembler {
        ScanAssembler {
            max_range_m,
            ranges_mm: [NO_ECHO_MM; RANGES],
            arrived: 0,
            accepted: 0,
            incomplete: 0,
            last_seq: None,
        }
    }

    /// A SONAR_BANK frame.
    pub fn bank(&mut self, bank: u8, ranges_mm: [u16; PER_BANK]) -> Result<(), ScanError> {
        let k = usize::from(bank);
        let slot = self
            .ranges_mm
            .get_mut(k * PER_BANK..(k + 1) * PER_BANK)
            .ok_or(ScanError::NoSuchBank(bank))?;
        slot.copy_from_slice(&ranges_mm);
        self.arrived |= 1 << bank;
        Ok(())
    }

    /// A SONAR_SCAN_DONE frame read at `now_s`: the scan, if every bank
    /// came. Either way the next scan starts empty.
    pub fn done(&mut self, seq: u16, now_s: f64) -> Result<Scan, ScanError> {
        let arrived = std::mem::take(&mut self.arrived);
        let ranges = std::mem::replace(&mut self.ranges_mm, [NO_ECHO_MM; RANGES]);
        self.last_seq = Some(seq);
        let all = (1u8 << BANKS) - 1;
        if arrived != all {
            self.incomplete += 1;
            return Err(ScanError::Incomplete {
                seq,
                missing: all & !arrived,
            });
        }
        self.accepted += 1;
        Ok(Scan {
            ranges: ranges.iter().map(|&mm| self.metres(mm)).collect(),
            taken_at_s: now_s,
        })
    }

    /// Scans accepted and dropped as incomplete.
    pub fn counts(&self) -> (u64, u64) {
        (self.accepted, self.incomplete)
    }

    /// The newest DONE's sequence number.
    pub fn last_seq(&self) -> Option<u16> {
        self.last_seq
    }

    fn metres(&self, mm: u16) -> f64 {
        if mm == NO_ECHO_MM {
            self.max_range_m
        } else {
            f64::from(mm) / 1000.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn four_banks_and_done_make_a_scan_in_metres() {
        let mut a = ScanAssembler::new(10.7);
        for b in 0..4u8 {
            let base = 1000 * u16::from(b);
            a.bank(b, [base + 150, base + 250, NO_ECHO_MM, base + 999]).unwrap();
        }
        let scan = a.done(7, 1.25).unwrap();
        assert_eq!(scan.taken_at_s, 1.25);
        assert_eq!(scan.ranges.len(), 16);
        assert_eq!(&scan.ranges[..4], &[0.15, 0.25, 10.7, 0.999]);
        assert_eq!(&scan.ranges[12..], &[3.15, 3.25, 10.7, 3.999]);
        assert_eq!((a.counts(), a.last_seq()), ((1, 0), Some(7)));
    }

    #[test]
    fn a_missing_bank_drops_the_scan_and_the_next_starts_afresh() {
        let mut a = ScanAssembler::new(5.0);
        for b in [0u8, 1, 3] {
            a.bank(b, [500; 4]).unwrap();
        }
        assert_eq!(
            a.done(1, 0.1),
            Err(ScanError::Incomplete {
                seq: 1,
                missing: 0b0100
            })
        );
        // Banks from before the DONE do not count towards the next scan.
        a.bank(2, [600; 4]).unwrap();
        assert_eq!(
            a.done(2, 0.2),
            Err(ScanError::Incomplete {
                seq: 2,
                missing: 0b1011
            })
        );
        assert_eq!(a.counts(), (0, 2));
        for b in 0..4u8 {
            a.bank(b, [700; 4]).unwrap();
        }
        // A repeated bank keeps the later ranges.
        a.bank(0, [800; 4]).unwrap();
        let scan = a.done(3, 0.3).unwrap();
        assert_eq!((scan.ranges[0], scan.ranges[4]), (0.8, 0.7));
        assert_eq!(a.bank(4, [0; 4]), Err(ScanError::NoSuchBank(4)));
    }
}

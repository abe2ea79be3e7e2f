//! Trace replay: per-packet delay and loss from a measured path (ours, not
//! netem's).
//!
//! A trace is a CSV file with the header `t_s,delay_ms,loss`. Its time counts
//! from its first row, whatever that row's `t_s` (0, or a Unix time from a
//! log): at time `t` since the link's first packet, the link has the delay and
//! loss probability of the last row with `t_s - first_t_s <= t`, so the first
//! row applies at once. Past the end the last row holds, or with `loop` the
//! trace starts again; the last row then lasts as long as the gap before it,
//! so an evenly sampled log (a ping every second) loops without a seam and
//! its period is `last_t_s - first_t_s` plus that gap. `loss` is a
//! probability from 0 to 1, so a ping log's 0/1 per probe works as is.

use std::path::Path;

/// The header a trace file must start with.
const HEADER: [&str; 3] = ["t_s", "delay_ms", "loss"];

/// A delay/loss time series.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trace {
    rows: Vec<Row>,
}

/// One row, in the units the model uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Row {
    /// When the row starts (s), counted from the first row's `t_s`.
    pub(crate) t_s: f64,
    /// One-way delay (s).
    pub(crate) delay_s: f64,
    /// Loss probability, 0 to 1.
    pub(crate) loss: f64,
}

impl Trace {
    /// Parses CSV `text`; `source` names it in errors (usually the file name).
    pub fn parse(text: &str, source: &str) -> Result<Trace, TraceError> {
        let file = || source.to_owned();
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(true)
            .trim(csv::Trim::All)
            .comment(Some(b'#'))
            .from_reader(text.as_bytes());
        let header = reader.headers().map_err(|e| TraceError::Csv {
            file: file(),
            line: 1,
            source: e,
        })?;
        if header.iter().ne(HEADER) {
            return Err(TraceError::Header {
                file: file(),
                found: header.iter().collect::<Vec<_>>().join(","),
            });
        }
        let mut rows: Vec<Row> = Vec::new();
        for record in reader.records() {
            let record = record.map_err(|e| {
                let line = e.position().map_or(0, csv::Position::line);
                TraceError::Csv {
                    file: file(),
                    line,
                    source: e,
                }
            })?;
            let line = record.position().map_or(0, csv::Position::line);
            let field = |k: usize| -> Result<f64, TraceError> {
                let text = record.get(k).unwrap_or("");
                let bad = |why: &'static str| TraceError::Field {
                    file: file(),
                    line,
                    column: HEADER[k],
                    value: text.to_owned(),
                    why,
                };
                let v: f64 = text.parse().map_err(|_| bad("is not a number"))?;
                if !v.is_finite() {
                    return Err(bad("must be finite"));
                }
                if v < 0.0 {
                    return Err(bad("cannot be negative"));
                }
                if k == 2 && v > 1.0 {
                    return Err(bad("is a probability and cannot exceed 1"));
                }
                Ok(v)
            };
            let row = Row {
                t_s: field(0)?,
                delay_s: field(1)? / 1000.0,
                loss: field(2)?,
            };
            if let Some(prev) = rows.last()
                && row.t_s <= prev.t_s
            {
                return Err(TraceError::NotIncreasing {
                    file: file(),
                    line,
                    t_s: row.t_s,
                    previous: prev.t_s,
                });
            }
            rows.push(row);
        }
        let Some(origin_s) = rows.first().map(|r| r.t_s) else {
            return Err(TraceError::Empty { file: file() });
        };
        for row in &mut rows {
            row.t_s -= origin_s;
        }
        Ok(Trace { rows })
    }

    /// Reads and parses the trace file at `path`.
    pub fn read(path: &Path) -> Result<Trace, TraceError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| TraceError::Read {
            file: name.clone(),
            source: e,
        })?;
        Trace::parse(&text, &name)
    }

    /// Rows in the trace.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether it has no rows (only the `Default` one; parsing refuses it).
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The row in force `t_s` seconds after the first packet.
    pub(crate) fn at(&self, t_s: f64, looped: bool) -> Option<Row> {
        // Rows start at 0 and strictly increase in t_s (made so in parse),
        // so the period below is positive and the first row covers t = 0.
        let last = self.rows.last()?;
        let mut t = t_s.max(0.0);
        if looped && let Some(before_last) = self.rows.len().checked_sub(2).and_then(|k| self.rows.get(k)) {
            let period = last.t_s + (last.t_s - before_last.t_s);
            t %= period;
        }
        let k = self.rows.partition_point(|r| r.t_s <= t);
        self.rows.get(k.saturating_sub(1)).copied()
    }
}

/// A trace file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum TraceError {
    /// The file could not be read.
    #[error("cannot read trace file {file}: {source}")]
    Read {
        /// The file.
        file: String,
        /// Why.
        source: std::io::Error,
    },
    /// The CSV is malformed (unequal field counts, bad UTF-8).
    #[error("trace file {file} line {line}: {source}; each row is t_s,delay_ms,loss")]
    Csv {
        /// The file.
        file: String,
        /// 1-based line.
        line: u64,
        /// What the CSV reader said.
        source: csv::Error,
    },
    /// The first line is not `t_s,delay_ms,loss`.
    #[error("trace file {file} line 1: header is `{found}`; it must be `t_s,delay_ms,loss`")]
    Header {
        /// The file.
        file: String,
        /// The header found.
        found: String,
    },
    /// A value is not a finite non-negative number (or a loss above 1).
    #[error("trace file {file} line {line}: {column} `{value}` {why}")]
    Field {
        /// The file.
        file: String,
        /// 1-based line.
        line: u64,
        /// Which column.
        column: &'static str,
        /// The text found.
        value: String,
        /// What is wrong with it.
        why: &'static str,
    },
    /// `t_s` does not increase.
    #[error("trace file {file} line {line}: t_s {t_s} does not follow {previous}; rows must have increasing t_s")]
    NotIncreasing {
        /// The file.
        file: String,
        /// 1-based line.
        line: u64,
        /// This row's time.
        t_s: f64,
        /// The previous row's time.
        previous: f64,
    },
    /// The file has a header but no rows.
    #[error("trace file {file}: no rows; add at least one t_s,delay_ms,loss row")]
    Empty {
        /// The file.
        file: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trace(text: &str) -> Trace {
        match Trace::parse(text, "t.csv") {
            Ok(t) => t,
            Err(e) => panic!("{e}"),
        }
    }

    fn err(text: &str) -> String {
        match Trace::parse(text, "t.csv") {
            Ok(t) => panic!("should fail, got {t:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn parses_rows_in_model_units() {
        let t = trace("t_s,delay_ms,loss\n0,10,0\n1.5, 20.5 ,0.25\n# a comment\n3,0,1\n");
        assert_eq!(t.len(), 3);
        assert_eq!(
            t.rows[1],
            Row {
                t_s: 1.5,
                delay_s: 0.0205,
                loss: 0.25
            }
        );
    }

    #[test]
    fn lookup_holds_or_loops() {
        let t = trace("t_s,delay_ms,loss\n0,10,0\n1,20,0\n2,30,0.5\n");
        let delay = |s: f64, looped: bool| t.at(s, looped).unwrap().delay_s * 1000.0;
        assert_eq!(delay(0.0, false), 10.0);
        assert_eq!(delay(-1.0, false), 10.0, "before the first packet, the first row");
        assert_eq!(delay(0.999, false), 10.0);
        assert_eq!(delay(1.0, false), 20.0);
        assert_eq!(delay(2.5, false), 30.0);
        assert_eq!(delay(100.0, false), 30.0, "past the end the last row holds");
        // Period 2 + (2 - 1) = 3 s.
        assert_eq!(delay(2.5, true), 30.0);
        assert_eq!(delay(3.5, true), 10.0);
        assert_eq!(delay(4.0, true), 20.0);
        assert_eq!(delay(5.2, true), 30.0);
        let one = trace("t_s,delay_ms,loss\n0,5,0\n");
        assert_eq!(one.at(1e6, true).unwrap().delay_s, 0.005);
    }

    /// A log with absolute timestamps (here Unix time, or a capture that
    /// starts at 5 s) replays exactly as the same rows from 0: its first
    /// row applies at once, and its loop period is its span plus its last
    /// gap, not its first t_s plus those.
    #[test]
    fn time_counts_from_the_first_row() {
        let rows = ["10,0", "20,0", "30,0.5"];
        let at = |t0: f64| {
            let text: String = rows
                .iter()
                .enumerate()
                .map(|(k, r)| format!("{},{r}\n", t0 + k as f64))
                .collect();
            trace(&format!("t_s,delay_ms,loss\n{text}"))
        };
        let zero = at(0.0);
        for t0 in [5.0, 1_700_000_000.0] {
            let shifted = at(t0);
            assert_eq!(shifted, zero, "first t_s {t0}: rows are counted from the first");
            for k in 0..100 {
                let s = f64::from(k) * 0.137;
                for looped in [false, true] {
                    assert_eq!(
                        shifted.at(s, looped),
                        zero.at(s, looped),
                        "t0 {t0}, t {s}, loop {looped}"
                    );
                }
            }
            let delay = |s: f64, looped: bool| shifted.at(s, looped).unwrap().delay_s * 1000.0;
            assert_eq!(delay(0.0, false), 10.0, "the first row at the first packet");
            assert_eq!(delay(1.0, false), 20.0);
            assert_eq!(delay(3.0, true), 10.0, "the loop's period is 3 s");
        }
    }

    #[test]
    fn errors_name_file_and_line() {
        assert_eq!(
            err("time,delay,loss\n0,1,0\n"),
            "trace file t.csv line 1: header is `time,delay,loss`; it must be `t_s,delay_ms,loss`"
        );
        assert_eq!(
            err("t_s,delay_ms,loss\n0,1,0\n1,x,0\n"),
            "trace file t.csv line 3: delay_ms `x` is not a number"
        );
        assert_eq!(
            err("t_s,delay_ms,loss\n0,-1,0\n"),
            "trace file t.csv line 2: delay_ms `-1` cannot be negative"
        );
        assert_eq!(
            err("t_s,delay_ms,loss\n0,1,1.5\n"),
            "trace file t.csv line 2: loss `1.5` is a probability and cannot exceed 1"
        );
        assert_eq!(
            err("t_s,delay_ms,loss\n0,inf,0\n"),
            "trace file t.csv line 2: delay_ms `inf` must be finite"
        );
        assert_eq!(
            err("t_s,delay_ms,loss\n0,1,0\n2,1,0\n2,1,0\n"),
            "trace file t.csv line 4: t_s 2 does not follow 2; rows must have increasing t_s"
        );
        assert_eq!(
            err("t_s,delay_ms,loss\n"),
            "trace file t.csv: no rows; add at least one t_s,delay_ms,loss row"
        );
        assert!(err("t_s,delay_ms,loss\n0,1,0\n1,2\n").starts_with("trace file t.csv line 3: "));
        let missing = Trace::read(Path::new("/nonexistent/trace.csv"))
            .unwrap_err()
            .to_string();
        assert!(
            missing.starts_with("cannot read trace file /nonexistent/trace.csv: "),
            "{missing}"
        );
    }
}

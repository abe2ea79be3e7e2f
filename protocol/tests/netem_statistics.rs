//! The netem model against the numbers it is configured with, over many
//! seeded packets: delay shape and correlation, each loss model, duplicate,
//! reorder, corrupt, rate, limit, slot and trace replay. Protects against an
//! impairment that parses but does not do what `tc` would.
//!
//! Tolerances are five standard errors for the sample size (batch means
//! where successive packets are correlated), so a seeded run passes with a
//! wide margin and a wrong model fails.

use std::io::Write;

use teleop_protocol::netem::{Netem, NetemError, NetemSpec, Stats, Verdict};

/// One delivered copy.
#[derive(Debug, Clone)]
struct Delivery {
    id: u32,
    sent_s: f64,
    at_s: f64,
    payload: Vec<u8>,
}

/// What happened to `n` packets of `size` bytes sent every `spacing_s`.
struct Run {
    deliveries: Vec<Delivery>,
    verdicts: Vec<Verdict>,
    /// `len()` just before each enqueue.
    backlog: Vec<usize>,
    stats: Stats,
}

fn spec(text: &str) -> NetemSpec {
    match text.parse() {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    }
}

fn payload(id: u32, size: usize) -> Vec<u8> {
    let mut p = id.to_le_bytes().to_vec();
    p.resize(size.max(4), 0);
    p
}

/// Sends and collects every packet exactly when it is due.
fn run_spec(spec: &NetemSpec, seed: u64, n: u32, spacing_s: f64, size: usize, start_s: f64) -> Run {
    let mut link: Netem<Vec<u8>> = Netem::new(spec, seed);
    let mut run = Run {
        deliveries: Vec::new(),
        verdicts: Vec::new(),
        backlog: Vec::new(),
        stats: Stats::default(),
    };
    let collect = |link: &mut Netem<Vec<u8>>, until: f64, out: &mut Vec<Delivery>| {
        while let Some(due) = link.next_due_s().filter(|&d| d <= until) {
            let payload = link.dequeue(due).expect("dequeue at next_due_s returns a packet");
            let id = u32::from_le_bytes(payload[..4].try_into().unwrap());
            out.push(Delivery {
                id,
                sent_s: start_s + f64::from(id) * spacing_s,
                at_s: due,
                payload,
            });
        }
    };
    for id in 0..n {
        let t = start_s + f64::from(id) * spacing_s;
        collect(&mut link, t, &mut run.deliveries);
        run.backlog.push(link.len());
        run.verdicts.push(link.enqueue(t, payload(id, size)));
    }
    collect(&mut link, f64::INFINITY, &mut run.deliveries);
    assert!(link.is_empty());
    run.stats = link.stats();
    run
}

fn run(text: &str, n: u32, spacing_s: f64) -> Run {
    run_spec(&spec(text), 1, n, spacing_s, 16, 0.0)
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

fn sd(x: &[f64]) -> f64 {
    let m = mean(x);
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (x.len() - 1) as f64).sqrt()
}

fn lag1(x: &[f64]) -> f64 {
    let m = mean(x);
    let num: f64 = x.windows(2).map(|w| (w[0] - m) * (w[1] - m)).sum();
    let den: f64 = x.iter().map(|v| (v - m).powi(2)).sum();
    num / den
}

/// Standard error of the mean of a correlated series, by batch means.
fn batch_se(x: &[f64]) -> f64 {
    let batches = 50;
    let len = x.len() / batches;
    let means: Vec<f64> = x.chunks_exact(len).map(mean).collect();
    sd(&means) / (means.len() as f64).sqrt()
}

fn assert_near(what: &str, got: f64, want: f64, tolerance: f64) {
    assert!(
        (got - want).abs() <= tolerance,
        "{what}: got {got}, want {want} ± {tolerance}"
    );
}

/// Delays (s) by packet id, for runs without loss or duplication.
fn delays(run: &Run) -> Vec<f64> {
    let mut d = vec![f64::NAN; run.verdicts.len()];
    for x in &run.deliveries {
        d[x.id as usize] = x.at_s - x.sent_s;
    }
    assert!(d.iter().all(|v| v.is_finite()), "every packet delivered once");
    d
}

/// Checks mean and sd of `(delay - 100ms) / 20ms` against a shape with
/// kurtosis `kurtosis` (for the standard error of the sd).
fn check_shape(extra: &str, mean_z: f64, sd_z: f64, kurtosis: f64) -> Vec<f64> {
    let n = 20_000;
    let r = run(&format!("delay 100ms 20ms {extra}"), n, 0.001);
    let z: Vec<f64> = delays(&r).iter().map(|d| (d - 0.1) / 0.02).collect();
    let n = f64::from(n);
    assert_near(&format!("{extra}: mean z"), mean(&z), mean_z, 5.0 * sd_z / n.sqrt());
    assert_near(
        &format!("{extra}: sd z"),
        sd(&z),
        sd_z,
        5.0 * sd_z * ((kurtosis - 1.0) / (4.0 * n)).sqrt(),
    );
    z
}

#[test]
fn uniform_jitter_spans_delay_plus_minus_jitter() {
    let z = check_shape("", 0.0, 1.0 / 3f64.sqrt(), 1.8);
    assert!(z.iter().all(|&v| (-1.0 - 1e-9..=1.0 + 1e-9).contains(&v)));
    // Spread over the whole range, not bunched in the middle.
    assert!(z.iter().any(|&v| v < -0.99) && z.iter().any(|&v| v > 0.99));
}

#[test]
fn normal_distribution_is_standard_normal() {
    let z = check_shape("distribution normal", 0.0, 1.0, 3.0);
    let within_one = z.iter().filter(|v| v.abs() < 1.0).count() as f64 / z.len() as f64;
    assert_near(
        "P(|z| < 1)",
        within_one,
        0.6827,
        5.0 * (0.6827f64 * 0.3173 / z.len() as f64).sqrt(),
    );
}

/// iproute2's pareto.c: `(v^(-1/3) - 1.5) * 4/3` for v uniform in (0, 1],
/// clipped at 32767/8192 by the 16-bit table. Its moments, in closed form.
fn pareto_table_moments() -> (f64, f64) {
    let c = 32767.0 / 8192.0;
    let vc = (1.5f64 + 0.75 * c).powi(-3);
    let m1 = c * vc + (4.0 / 3.0) * (1.5 * (1.0 - vc.powf(2.0 / 3.0)) - 1.5 * (1.0 - vc));
    let m2 = c * c * vc
        + (16.0 / 9.0) * (3.0 * (1.0 - vc.powf(1.0 / 3.0)) - 4.5 * (1.0 - vc.powf(2.0 / 3.0)) + 2.25 * (1.0 - vc));
    (m1, (m2 - m1 * m1).sqrt())
}

#[test]
fn pareto_follows_iproute2s_table() {
    let (m, s) = pareto_table_moments();
    // The numbers tc-netem users get (not mean 0, sd 1).
    assert_near("table mean", m, -0.0329, 0.0001);
    assert_near("table sd", s, 0.8209, 0.0001);
    let z = check_shape("distribution pareto", m, s, 11.4);
    // Pareto is bounded below at (1 - 1.5) * 4/3 and has a long right tail.
    assert!(z.iter().all(|&v| v >= -2.0 / 3.0 - 1e-6));
    assert!(z.iter().filter(|&&v| v > 2.0).count() > z.iter().filter(|&&v| v < -0.6).count() / 20);
}

#[test]
fn paretonormal_follows_iproute2s_table() {
    // Mean and sd of paretonormal.c's `(normal + 3 * pareto) / 4` at the same
    // quantile, clipped as its table is (2·10⁶-point quadrature).
    check_shape("distribution paretonormal", -0.024692, 0.834936, 7.9);
}

#[test]
fn correlation_gives_lag_one_autocorrelation_and_narrows_the_spread() {
    let n = 20_000;
    let rho = 0.5;
    let z: Vec<f64> = delays(&run("delay 100ms 20ms 50%", n, 0.001))
        .iter()
        .map(|d| (d - 0.1) / 0.02)
        .collect();
    let n = f64::from(n);
    assert_near(
        "lag-1 autocorrelation",
        lag1(&z),
        rho,
        5.0 * ((1.0 - rho * rho) / n).sqrt(),
    );
    // u = ρ·u' + (1-ρ)·fresh has variance (1/12)(1-ρ)/(1+ρ); z = 2u - 1.
    let want_sd = (4.0 / 12.0 * (1.0 - rho) / (1.0 + rho)).sqrt();
    let se = want_sd * ((3.0 - 1.0) / (4.0 * n) * (1.0 + rho * rho) / (1.0 - rho * rho)).sqrt();
    assert_near("correlated sd", sd(&z), want_sd, 5.0 * se);
    let plain = delays(&run("delay 100ms 20ms", 20_000, 0.001));
    assert_near("uncorrelated lag-1", lag1(&plain), 0.0, 5.0 / n.sqrt());
}

/// Loss indicators (1 = lost) in offer order.
fn losses(text: &str, n: u32) -> Vec<f64> {
    run(text, n, 0.001)
        .verdicts
        .iter()
        .map(|v| f64::from(u8::from(*v == Verdict::Lost)))
        .collect()
}

#[test]
fn random_loss_rate() {
    let n = 50_000;
    let lost = losses("loss 5%", n);
    assert_near(
        "loss rate",
        mean(&lost),
        0.05,
        5.0 * (0.05f64 * 0.95 / f64::from(n)).sqrt(),
    );
    assert_near("independent", lag1(&lost), 0.0, 5.0 / f64::from(n).sqrt());
}

#[test]
fn correlated_loss_is_bursty_and_rarer_as_in_the_kernel() {
    // netem's correlated uniform narrows around 0.5, so `loss 20% 25%` loses
    // ~10%. Reference: the stationary law of u = ρu' + (1-ρ)f, solved
    // numerically (rate 0.10194, lag-1 0.13036).
    let n = 50_000;
    let lost = losses("loss 20% 25%", n);
    assert_near("correlated loss rate", mean(&lost), 0.10194, 5.0 * batch_se(&lost));
    assert_near("loss lag-1", lag1(&lost), 0.13036, 5.0 / f64::from(n).sqrt());
}

#[test]
fn gilbert_elliott_loss_rate_is_its_stationary_mix() {
    let (p, r, one_minus_h, one_minus_k) = (0.05, 0.40, 0.80, 0.02);
    let lost = losses("loss gemodel 5% 40% 80% 2%", 200_000);
    let bad = p / (p + r);
    let want = bad * one_minus_h + (1.0 - bad) * one_minus_k;
    assert_near("GE loss rate", mean(&lost), want, 5.0 * batch_se(&lost));
}

#[test]
fn gilbert_bursts_are_geometric_with_mean_one_over_r() {
    // 1-h = 100%, 1-k = 0%: a packet is lost exactly when it finds BAD.
    let r = 0.3;
    let lost = losses("loss gemodel 1% 30%", 300_000);
    let mut bursts = Vec::new();
    let mut run_len = 0u32;
    for &l in &lost {
        if l > 0.0 {
            run_len += 1;
        } else if run_len > 0 {
            bursts.push(run_len);
            run_len = 0;
        }
    }
    let k = bursts.len() as f64;
    assert!(k > 2000.0, "{k} bursts");
    let lengths: Vec<f64> = bursts.iter().map(|&b| f64::from(b)).collect();
    assert_near(
        "mean burst",
        mean(&lengths),
        1.0 / r,
        5.0 * (1.0 - r).sqrt() / r / k.sqrt(),
    );
    for len in 1..=4 {
        let want = (1.0 - r).powi(len - 1) * r;
        let got = bursts.iter().filter(|&&b| b == len as u32).count() as f64 / k;
        assert_near(
            &format!("P(burst = {len})"),
            got,
            want,
            5.0 * (want * (1.0 - want) / k).sqrt(),
        );
    }
    assert_near("GE rate", mean(&lost), 0.01 / (0.01 + r), 5.0 * batch_se(&lost));
}

#[test]
fn four_state_loss_rate_is_its_stationary_solution() {
    let (p13, p31, p32, p23, p14) = (0.01, 0.30, 0.10, 0.50, 0.005);
    // States 1..4 as in sch_netem.c; rows are "from".
    let m = [
        [1.0 - p13 - p14, 0.0, p13, p14],
        [0.0, 1.0 - p23, p23, 0.0],
        [p31, p32, 1.0 - p31 - p32, 0.0],
        [1.0, 0.0, 0.0, 0.0],
    ];
    let mut pi = [0.25; 4];
    for _ in 0..20_000 {
        let mut next = [0.0; 4];
        for (from, row) in m.iter().enumerate() {
            for (to, p) in row.iter().enumerate() {
                next[to] += pi[from] * p;
            }
        }
        pi = next;
    }
    let want = pi[2] + pi[3];
    let lost = losses("loss state 1% 30% 10% 50% 0.5%", 200_000);
    assert_near("4-state loss rate", mean(&lost), want, 5.0 * batch_se(&lost));
    // A Bernoulli model at the same rate would not cluster.
    assert!(lag1(&lost) > 0.3, "lag-1 {}", lag1(&lost));
}

#[test]
fn duplicate_fraction_and_copies() {
    let n = 20_000;
    let r = run("duplicate 10%", n, 0.001);
    let twice = r
        .verdicts
        .iter()
        .filter(|v| **v == Verdict::Queued { copies: 2 })
        .count() as f64;
    assert_eq!(twice, r.stats.duplicated as f64);
    assert_near(
        "duplicate fraction",
        twice / f64::from(n),
        0.1,
        5.0 * (0.1f64 * 0.9 / f64::from(n)).sqrt(),
    );
    let mut seen = vec![0u32; n as usize];
    for d in &r.deliveries {
        seen[d.id as usize] += 1;
        assert_eq!(d.payload, payload(d.id, 16));
    }
    for (id, v) in r.verdicts.iter().enumerate() {
        let want = if *v == (Verdict::Queued { copies: 2 }) { 2 } else { 1 };
        assert_eq!(seen[id], want, "packet {id}");
    }
}

/// Ids sent at once by `reorder` (no delay), in offer order.
fn reordered_ids(r: &Run) -> Vec<u32> {
    let mut ids: Vec<u32> = r
        .deliveries
        .iter()
        .filter(|d| d.at_s == d.sent_s)
        .map(|d| d.id)
        .collect();
    ids.sort_unstable();
    ids
}

#[test]
fn reorder_with_gap() {
    let n = 20_000;
    let p = 0.25;
    let gap = 5.0;
    let r = run("delay 10ms reorder 25% gap 5", n, 0.001);
    let ids = reordered_ids(&r);
    assert_eq!(ids.len() as u64, r.stats.reordered);
    // gap-1 packets are always delayed, then each goes ahead with p: cycles
    // of (gap - 1) + Geometric(p) packets.
    let cycle = gap - 1.0 + 1.0 / p;
    let cycle_var = (1.0 - p) / (p * p);
    let se = (f64::from(n) * cycle_var / cycle.powi(3)).sqrt() / f64::from(n);
    assert_near(
        "reordered fraction",
        ids.len() as f64 / f64::from(n),
        1.0 / cycle,
        5.0 * se,
    );
    assert!(ids.windows(2).all(|w| w[1] - w[0] >= 5), "at least gap apart");
    // Each one overtakes the packets sent in the 10 ms before it.
    let position: std::collections::HashMap<u32, usize> =
        r.deliveries.iter().enumerate().map(|(i, d)| (d.id, i)).collect();
    let overtook = ids
        .iter()
        .filter(|&&id| id > 20 && position[&id] < position[&(id - 1)])
        .count();
    assert!(overtook as f64 > 0.95 * ids.len() as f64);
}

#[test]
fn reorder_without_gap_is_a_plain_fraction() {
    let n = 20_000;
    let r = run("delay 10ms reorder 25%", n, 0.001);
    let frac = reordered_ids(&r).len() as f64 / f64::from(n);
    assert_near(
        "reordered fraction",
        frac,
        0.25,
        5.0 * (0.25f64 * 0.75 / f64::from(n)).sqrt(),
    );
}

#[test]
fn corrupt_flips_exactly_one_uniform_bit() {
    let n = 20_000u32;
    let mut link: Netem<Vec<u8>> = Netem::new(&spec("corrupt 10%"), 3);
    let mut flipped_bytes = vec![0u32; 32];
    let mut corrupted = 0u32;
    for i in 0..n {
        let original: Vec<u8> = (0..32u32)
            .map(|k| (i.wrapping_mul(31).wrapping_add(k * 7)) as u8)
            .collect();
        link.enqueue(f64::from(i), original.clone());
        let got = link.dequeue(f64::from(i)).expect("no delay: out at once");
        let diff: Vec<u32> = original.iter().zip(&got).map(|(a, b)| (a ^ b).count_ones()).collect();
        match diff.iter().sum::<u32>() {
            0 => {}
            1 => {
                corrupted += 1;
                flipped_bytes[diff.iter().position(|&d| d == 1).unwrap()] += 1;
            }
            bits => panic!("packet {i}: {bits} bits changed"),
        }
    }
    assert_eq!(u64::from(corrupted), link.stats().corrupted);
    let frac = f64::from(corrupted) / f64::from(n);
    assert_near(
        "corrupt fraction",
        frac,
        0.1,
        5.0 * (0.1f64 * 0.9 / f64::from(n)).sqrt(),
    );
    // Uniform over the bytes: chi-square with 31 degrees of freedom.
    let expected = f64::from(corrupted) / 32.0;
    let chi2: f64 = flipped_bytes
        .iter()
        .map(|&c| (f64::from(c) - expected).powi(2) / expected)
        .sum();
    assert!(chi2 < 31.0 + 5.0 * 62f64.sqrt(), "chi-square {chi2}: {flipped_bytes:?}");

    let mut link: Netem<Vec<u8>> = Netem::new(&spec("corrupt 100%"), 3);
    link.enqueue(0.0, Vec::new());
    assert_eq!(link.dequeue(0.0), Some(Vec::new()));
}

/// Payload throughput (bit/s) from the first to the last delivery.
fn throughput(r: &Run, size: usize) -> f64 {
    let first = r.deliveries.first().unwrap().at_s;
    let last = r.deliveries.last().unwrap().at_s;
    (r.deliveries.len() - 1) as f64 * size as f64 * 8.0 / (last - first)
}

#[test]
fn rate_limits_a_saturated_sender_and_tail_drops() {
    // 125-byte packets every 0.5 ms are 2 mbit/s offered into 1 mbit/s.
    let n = 20_000;
    let r = run_spec(&spec("rate 1mbit"), 1, n, 0.0005, 125, 0.0);
    assert_near("throughput", throughput(&r, 125), 1e6, 0.02e6);
    assert!(r.stats.dropped > 5_000, "{:?}", r.stats);
    assert!(r.backlog.iter().all(|&l| l <= 1000), "default limit 1000");
    // Order is kept and nothing is lost but what the limit dropped.
    assert!(r.deliveries.windows(2).all(|w| w[0].id < w[1].id));
    assert_eq!(r.stats.delivered + r.stats.dropped, u64::from(n));

    // Per-packet overhead counts on the wire: 125 + 25 bytes per packet.
    let r = run_spec(&spec("rate 1mbit 25"), 1, n, 0.0005, 125, 0.0);
    assert_near(
        "throughput with overhead",
        throughput(&r, 125),
        1e6 * 125.0 / 150.0,
        0.02e6,
    );

    // Tail drop: a packet is dropped exactly when the queue holds `limit`.
    let r = run_spec(&spec("delay 10ms rate 1mbit limit 50"), 1, 5_000, 0.0005, 125, 0.0);
    for (i, (v, &len)) in r.verdicts.iter().zip(&r.backlog).enumerate() {
        assert_eq!(*v == Verdict::Dropped, len >= 50, "packet {i}: {v:?} with {len} queued");
    }
    assert!(r.stats.dropped > 1_000);
}

#[test]
fn slot_delivers_in_groups() {
    // 4 packets per 20 ms into slots of 20 ms carrying at most 3.
    let r = run("delay 1ms slot 20ms packets 3", 4_000, 0.005);
    let mut groups: Vec<(f64, usize)> = Vec::new();
    for d in &r.deliveries {
        assert!(d.at_s - d.sent_s >= 0.001 - 1e-12);
        match groups.last_mut() {
            Some((t, k)) if *t == d.at_s => *k += 1,
            _ => groups.push((d.at_s, 1)),
        }
    }
    assert!(groups.iter().all(|&(_, k)| k <= 3), "at most 3 per slot");
    assert!(
        groups.windows(2).all(|w| w[1].0 - w[0].0 >= 0.02 - 1e-9),
        "slots at least 20 ms apart"
    );
    let mean_group = r.deliveries.len() as f64 / groups.len() as f64;
    assert!(mean_group > 2.0, "packets are grouped: {mean_group} per slot");

    // Saturated: every slot is full and the gaps are the drawn intervals,
    // uniform in [10 ms, 30 ms].
    let r = run("slot 10ms 30ms packets 2", 20_000, 0.002);
    let mut sizes: Vec<(f64, usize)> = Vec::new();
    for d in &r.deliveries {
        match sizes.last_mut() {
            Some((t, k)) if *t == d.at_s => *k += 1,
            _ => sizes.push((d.at_s, 1)),
        }
    }
    assert!(sizes[..sizes.len() - 1].iter().all(|&(_, k)| k == 2), "two per slot");
    let instants: Vec<f64> = sizes.iter().map(|&(t, _)| t).collect();
    let gaps: Vec<f64> = instants.windows(2).map(|w| w[1] - w[0]).collect();
    assert!(gaps.iter().all(|&g| (0.01 - 1e-9..=0.03 + 1e-9).contains(&g)));
    let sd_uniform = 0.02 / 12f64.sqrt();
    assert_near(
        "mean slot gap",
        mean(&gaps),
        0.02,
        5.0 * sd_uniform / (gaps.len() as f64).sqrt(),
    );
}

fn trace_file(rows: &str) -> tempfile::NamedTempFile {
    let mut f = tempfile::NamedTempFile::new().unwrap();
    write!(f, "t_s,delay_ms,loss\n{rows}").unwrap();
    f
}

#[test]
fn trace_replay_applies_the_rows() {
    let file = trace_file("0,10,0\n1,50,0\n2,20,1\n3,5,0.5\n");
    let path = file.path().display().to_string();
    for looped in [false, true] {
        let text = if looped {
            format!("trace {path} loop")
        } else {
            format!("trace {path}")
        };
        let spec = match NetemSpec::load(&text) {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(spec.to_string(), text);
        // From t = 100 s: the trace's time zero is the first packet. The
        // spacing keeps every packet clear of a row boundary.
        let (start, spacing) = (100.0, 0.0099);
        let r = run_spec(&spec, 1, 800, spacing, 16, start);
        let row = |t: f64| {
            let t = if looped { t % 4.0 } else { t };
            match t {
                t if t < 1.0 => (0.010, 0.0),
                t if t < 2.0 => (0.050, 0.0),
                t if t < 3.0 => (0.020, 1.0),
                _ => (0.005, 0.5),
            }
        };
        let mut late_losses = Vec::new();
        for (id, v) in r.verdicts.iter().enumerate() {
            let t = id as f64 * spacing;
            let (_, loss) = row(t);
            if loss == 1.0 {
                assert_eq!(*v, Verdict::Lost, "t = {t}");
            } else if loss == 0.0 {
                assert_ne!(*v, Verdict::Lost, "t = {t}");
            } else {
                late_losses.push(f64::from(u8::from(*v == Verdict::Lost)));
            }
        }
        for d in &r.deliveries {
            let (delay, _) = row(d.sent_s - start);
            assert_near(&format!("delay at {}", d.sent_s), d.at_s - d.sent_s, delay, 1e-9);
        }
        let k = late_losses.len() as f64;
        assert_near("trace loss 0.5", mean(&late_losses), 0.5, 5.0 * (0.25 / k).sqrt());
    }
}

#[test]
fn trace_errors_name_the_file_and_line() {
    let file = trace_file("0,10,0\n1,ten,0\n");
    let path = file.path().display().to_string();
    match NetemSpec::load(&format!("loss 1% trace {path}")) {
        Err(NetemError::Trace(e)) => {
            assert_eq!(
                e.to_string(),
                format!("trace file {path} line 3: delay_ms `ten` is not a number")
            );
        }
        other => panic!("{other:?}"),
    }
    match NetemSpec::load("delay 10ms trace x.csv") {
        Err(NetemError::Parse(e)) => assert_eq!(e.token_index(), 2),
        other => panic!("{other:?}"),
    }
}

#[test]
fn enabling_loss_leaves_the_delay_draws_alone() {
    let without = run("delay 100ms 20ms", 2_000, 0.001);
    let with = run("delay 100ms 20ms loss 10%", 2_000, 0.001);
    let in_order = |r: &Run| {
        let mut d: Vec<(u32, f64)> = r.deliveries.iter().map(|d| (d.id, d.at_s - d.sent_s)).collect();
        d.sort_by_key(|&(id, _)| id);
        d.into_iter().map(|(_, delay)| delay).collect::<Vec<f64>>()
    };
    let (a, b) = (in_order(&without), in_order(&with));
    assert!(b.len() < a.len());
    // The surviving packets take the same sequence of delay draws.
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-9);
    }
}

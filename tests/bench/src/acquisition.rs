//! `flextrack-bench acquisition`: per-node receive rate, fresh rate, loss and fairness per
//! strategy, node count and channel model, against the paper's figures and the channel's bound.

use super::*;
use flextrack_ipc::Ipc;
use flextrack_service::Strategy;
use flextrack_shared::payload::NodeAddr;
use flextrack_shared::wire::OutputRate;
use flextrack_tests::{InProcessService, unique};
use serde_json::json;
use std::collections::HashMap;
use std::time::{Duration, Instant};

/// The paper's Figure 8a (round robin at 1 ms over Wi-Fi): 815 Hz with one node, 49 Hz with 17.
fn paper_8a(nodes: usize) -> Option<f64> {
    match nodes {
        1 => Some(815.0),
        17 => Some(49.0),
        _ => None,
    }
}

/// Capacity of the channel model for `n` nodes, per node: exchanges back to back, one on the
/// air at a time (two overlapping ones collide), each taking query air time + mean processing
/// delay + reply air time + `cycle0_us`, the measured cost of one exchange on plain loopback
/// (the software and emulator time that any strategy pays), each succeeding with
/// `(1 - loss)^2` and a lost one costing no more than a successful one, and no node asked more
/// often than every 1 ms.
fn capacity_bound(p: &flextrack_sim::channel::ChannelParams, n: usize, cycle0_us: f64) -> f64 {
    let q = (1.0 - p.loss).powi(2);
    let exchange_s = (p.air_time_us(1) + p.air_time_us(11) + p.proc_delay_us + cycle0_us) / 1e6;
    q * (1.0 / (n as f64 * exchange_s)).min(1000.0)
}

/// The prefix of the nodes' address pool for `n` nodes from `.1`: the service probes that, not
/// the whole /24 (as a deployment names its DHCP range): on a busy shared medium every probe
/// of an empty address costs air time.
pub(crate) fn scan_prefix(n: usize) -> u8 {
    if n <= 30 {
        27
    } else if n <= 62 {
        26
    } else {
        25
    }
}

/// Seconds from now until the statistics count `n` nodes; infinite when `limit` passed first
/// (a strategy that floods a shared medium drowns detection's probes too: the row measures
/// what it has, the missing nodes at 0 Hz).
pub(crate) fn wait_for_table(
    stats: &flextrack_ipc::Subscribing<flextrack_shared::payload::Statistics>,
    n: usize,
    limit: Duration,
) -> anyhow::Result<f64> {
    let begun = Instant::now();
    let mut seen = Vec::new();
    loop {
        seen.clear();
        stats.receive_all(Duration::from_millis(200), &mut seen)?;
        if seen.last().is_some_and(|s| s.count as usize >= n) {
            return Ok(begun.elapsed().as_secs_f64());
        }
        if begun.elapsed() > limit {
            return Ok(f64::INFINITY);
        }
    }
}

/// How long a row waits for detection to find every node.
const DETECT_LIMIT: Duration = Duration::from_secs(20);

struct Row {
    per_node: f64,
    /// New samples per node per second (repeats left out).
    fresh: f64,
    /// Queries per node per second (the service's statistics).
    query_hz: f64,
    loss: f64,
    jain: f64,
    rtt_p50: f64,
    /// Queries on the air at once at the end of the row (windowed strategies), else 0.
    window: u32,
    /// From the service's start until the statistics counted every node, s (infinite: not
    /// all found within `DETECT_LIMIT`).
    detect_s: f64,
}

fn measure(
    n: usize,
    strat: Strategy,
    channel: Option<flextrack_sim::channel::ChannelParams>,
    mode: flextrack_sim::node::Mode,
    seconds: f64,
    sensor_rate: OutputRate,
) -> anyhow::Result<Row> {
    let u = unique("bench-acq");
    let emu = flextrack_sim::Emulator::start(&flextrack_sim::SimConfig {
        channel,
        mode,
        sensor_rate,
        ..u.sim(n)
    })?;
    let mut cfg = u.service();
    cfg.strategy = strat;
    cfg.scan[0].prefix = scan_prefix(n);
    let svc = InProcessService::start(cfg);
    let ipc = Ipc::new(&u.topics, "bench")?;
    let sub = ipc.node_samples_subscriber()?;
    let stats = ipc.statistics_subscriber()?;
    // Wait until detection has found every node (on a lossy channel a probe and its answer
    // both get through only half the time: that can take a few sweeps), then let the
    // strategy settle (the adaptive window measures for up to 1.2 s after the last change).
    let detect_s = wait_for_table(&stats, n, DETECT_LIMIT)?;
    std::thread::sleep(Duration::from_millis(1500));
    while sub.try_receive()?.is_some() {}
    let mut per: HashMap<NodeAddr, (u64, u64)> = emu
        .nodes
        .iter()
        .map(|x| (NodeAddr::from(x.spec.addr), (0, 0)))
        .collect();
    let start = Instant::now();
    let mut batches = Vec::new();
    while start.elapsed().as_secs_f64() < seconds {
        batches.clear();
        sub.receive_all(Duration::from_millis(20), &mut batches)?;
        for b in &batches {
            for s in b.as_slice() {
                let e = per.entry(s.addr).or_default();
                e.0 += 1;
                if !s.has(flextrack_shared::payload::sample_flags::REPEAT) {
                    e.1 += 1;
                }
            }
        }
    }
    let dt = start.elapsed().as_secs_f64();
    let rates: Vec<f64> = per.values().map(|c| c.0 as f64 / dt).collect();
    let mean = rates.iter().sum::<f64>() / rates.len().max(1) as f64;
    let fresh = per.values().map(|c| c.1 as f64 / dt).sum::<f64>() / per.len().max(1) as f64;
    let mut last = Vec::new();
    stats.receive_all(Duration::from_millis(1200), &mut last)?;
    let window = last.last().map_or(0, |s| s.query_window);
    let (loss, rtt, query_hz) = last.last().map_or((f64::NAN, f64::NAN, f64::NAN), |s| {
        let ns = s.nodes();
        let k = ns.len().max(1) as f64;
        (
            ns.iter().map(|n| f64::from(n.loss)).sum::<f64>() / k,
            ns.iter().map(|n| f64::from(n.rtt_p50_us)).sum::<f64>() / k,
            ns.iter().map(|n| f64::from(n.query_hz)).sum::<f64>() / k,
        )
    });
    drop(svc);
    emu.stop();
    Ok(Row {
        per_node: mean,
        fresh,
        query_hz,
        loss,
        jain: jain(&rates),
        rtt_p50: rtt,
        window,
        detect_s,
    })
}

/// The channel models the benches run: none (plain loopback), wifi, wifi-degraded.
pub(crate) fn channel_params(
    name: &str,
) -> anyhow::Result<Option<flextrack_sim::channel::ChannelParams>> {
    use flextrack_sim::channel::ChannelParams;
    Ok(match name {
        "none" => None,
        "wifi" => Some(ChannelParams::wifi()),
        // A worse room: a third of the packets lost, nodes three times slower to answer.
        "wifi-degraded" => Some(ChannelParams {
            loss: 0.3,
            proc_delay_us: 300.0,
            proc_jitter_us: 75.0,
            ..ChannelParams::wifi()
        }),
        other => anyhow::bail!("unknown channel {other:?} (none, wifi, wifi-degraded)"),
    })
}

pub(crate) fn acquisition(
    nodes: &[usize],
    strategies: &[String],
    channels: &[String],
    auto_hz: &[f64],
    seconds: f64,
    sensor_hz: f64,
) -> anyhow::Result<serde_json::Value> {
    use flextrack_sim::channel::ChannelParams;
    use flextrack_sim::node::Mode;
    let sensor = sensor_rate(sensor_hz)?;
    println!(
        "acquisition on loopback, {seconds} s per row, sensors at {sensor_hz} Hz; channel wifi = the shared-medium model fitted to the paper's Figure 8"
    );
    println!(
        "{:>5}  {:<12} {:<7} {:>9} {:>11} {:>9} {:>8} {:>7} {:>9} {:>9} {:>6} {:>7} {:>11} {:>8}",
        "nodes",
        "strategy",
        "channel",
        "fresh_hz",
        "per_node_hz",
        "query_hz",
        "loss",
        "jain",
        "total_hz",
        "rtt_us",
        "window",
        "found_s",
        "bound_hz",
        "paper_hz"
    );
    let mut rows = Vec::new();
    // The cost of one exchange without the medium, for the capacity bound: 32 nodes queried
    // one at a time on plain loopback (enough nodes that the 1 kHz per-node cap does not bind).
    let base = measure(
        32,
        Strategy::Sequential,
        None,
        Mode::Query,
        2.0,
        OutputRate::Hz200,
    )?;
    // The sensors pace the queries now (200 Hz at most), so the cost is the measured round
    // trip of one exchange, not the rate of back-to-back exchanges.
    let loopback_rtt = base.rtt_p50;
    println!("one exchange on plain loopback (sequential, 32 nodes): {loopback_rtt:.1} us");
    for ch in channels {
        let params = channel_params(ch)?;
        for name in strategies {
            let strat = strategy(name)?;
            for &n in nodes {
                let r = measure(n, strat, params, Mode::Query, seconds, sensor)?;
                let bound = params.map(|p| capacity_bound(&p, n, loopback_rtt).min(sensor_hz));
                let paper = if ch == "wifi" && strat == Strategy::RoundRobin {
                    paper_8a(n)
                } else {
                    None
                };
                let fmt = |v: Option<f64>| v.map_or("-".to_owned(), |x| format!("{x:.1}"));
                println!(
                    "{n:>5}  {name:<12} {ch:<7} {:>9.1} {:>11.1} {:>9.1} {:>8.4} {:>7.4} {:>9.0} {:>9.0} {:>6} {:>7} {:>11} {:>8}",
                    r.fresh,
                    r.per_node,
                    r.query_hz,
                    r.loss,
                    r.jain,
                    r.per_node * n as f64,
                    r.rtt_p50,
                    if r.window > 0 {
                        r.window.to_string()
                    } else {
                        "-".into()
                    },
                    if r.detect_s.is_finite() {
                        format!("{:.1}", r.detect_s)
                    } else {
                        format!(">{}", DETECT_LIMIT.as_secs())
                    },
                    fmt(bound),
                    fmt(paper)
                );
                rows.push(json!({"nodes": n, "strategy": name, "channel": ch, "fresh_hz": r.fresh, "query_hz": r.query_hz, "sensor_hz": sensor_hz, "per_node_hz": r.per_node,
                                 "loss": r.loss, "jain": r.jain, "total_hz": r.per_node * n as f64,
                                 "rtt_p50_us": r.rtt_p50, "window": r.window, "detect_s": r.detect_s.is_finite().then_some(r.detect_s), "capacity_bound_hz": bound, "paper_hz": paper,
                                 "efficiency": bound.map(|b| r.fresh / b)}));
            }
        }
    }
    // Figure 8b: 17 auto-sending nodes, receive frequency against transmit frequency.
    let mut auto_rows = Vec::new();
    let auto_hz: Vec<f64> = auto_hz.iter().copied().filter(|h| *h > 0.0).collect();
    if !auto_hz.is_empty() {
        println!("\nauto-send (paper Figure 8b): 17 nodes, channel wifi, service passive");
        println!(
            "{:>8} {:>11} {:>8} {:>9}",
            "send_hz", "per_node_hz", "jain", "paper_hz"
        );
        println!(
            "(every datagram received counts, as the paper counts them; fresh {:.0}..)",
            sensor_hz
        );
        for &hz in &auto_hz {
            let mode = Mode::AutoSend {
                hz,
                jitter: Duration::from_millis(2),
                target: None,
            };
            let r = measure(
                17,
                Strategy::Passive,
                Some(ChannelParams::wifi()),
                mode,
                seconds,
                sensor,
            )?;
            let paper = if (hz - 40.0).abs() < 1e-9 {
                Some(32.0)
            } else {
                None
            };
            println!(
                "{hz:>8.0} {:>11.1} {:>8.4} {:>9}",
                r.per_node,
                r.jain,
                paper.map_or("-".into(), |p| format!("{p:.0}"))
            );
            auto_rows.push(json!({"nodes": 17, "strategy": "auto-send", "channel": "wifi", "send_hz": hz,
                                  "per_node_hz": r.per_node, "loss": 1.0 - r.per_node / hz, "jain": r.jain, "paper_hz": paper}));
        }
    }
    Ok(json!({"acquisition": rows, "auto_send": auto_rows, "loopback_exchange_us": loopback_rtt}))
}

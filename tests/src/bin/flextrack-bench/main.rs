//! `flextrack-bench`: the figures of the system, each subcommand a table on stdout
//! (`--json FILE` writes them too). Everything runs on loopback with the emulator.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use anyhow::Context;
use clap::{Parser, Subcommand};

mod bridge;
mod motion;
use flextrack_ipc::Ipc;
use flextrack_service::Strategy;
use flextrack_shared::payload::NodeAddr;
use flextrack_shared::wire::{FrameType, OutputRate};
use flextrack_tests::{ChildGuard, InProcessService, bin, unique};
use serde_json::json;
use std::collections::HashMap;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

#[derive(Parser)]
#[command(about = "flextrack benchmarks: acquisition rates, latency, loop jitter")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
    /// Also write every figure as JSON.
    #[arg(long, global = true)]
    json: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Per-node receive rate, loss and Jain's fairness index per strategy and node count.
    Acquisition {
        #[arg(long, default_value = "1,2,4,6,8,12,17,24,32", value_delimiter = ',')]
        nodes: Vec<usize>,
        #[arg(
            long,
            default_value = "round-robin,in-flight,sequential,adaptive",
            value_delimiter = ','
        )]
        strategies: Vec<String>,
        /// Channel models to run: none (plain loopback), wifi, wifi-degraded.
        #[arg(long, default_value = "none,wifi,wifi-degraded", value_delimiter = ',')]
        channels: Vec<String>,
        /// Also measure the paper's auto-send comparison (Figure 8b) at these transmit rates
        /// (0: not at all).
        #[arg(long, default_value = "10,20,30,40,50", value_delimiter = ',')]
        auto_send_hz: Vec<f64>,
        /// Measuring window per row, seconds (after detection has found every node, and 1.5 s more).
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// The emulated sensors' output rate, Hz (the JY901's fastest is 200).
        #[arg(long, default_value_t = 200.0)]
        sensor_rate: f64,
    },
    /// Node reply received -> sample (and skeleton frame) visible to a subscriber.
    Latency {
        #[arg(long, default_value_t = 17)]
        nodes: usize,
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// Channel model: none (plain loopback), wifi, wifi-degraded.
        #[arg(long, default_value = "none")]
        channel: String,
        /// Query strategy of the service.
        #[arg(long, default_value = "adaptive")]
        strategy: String,
        /// The emulated sensors' output rate, Hz.
        #[arg(long, default_value_t = 200.0)]
        sensor_rate: f64,
    },
    /// Both binding methods: the pose procedure and binding from a walk, bound / repeat /
    /// wrong over held-out virtual subjects per condition, per BVH clip for the walk; then the
    /// time a decision takes.
    Calibration {
        /// Sessions for the decision-time figures.
        #[arg(long, default_value_t = 200)]
        sessions: usize,
        /// Held-out virtual subjects per condition (0: timing only).
        #[arg(long, default_value_t = 1000)]
        subjects: usize,
        /// BVH clips to play through the performer for the walk method (scripts/fetch-clips.sh
        /// fetches them; skipped when the folder does not exist).
        #[arg(long, default_value = "target/clips")]
        clips: PathBuf,
        /// Sessions per clip.
        #[arg(long, default_value_t = 20)]
        per_clip: usize,
    },
    /// Query-loop period jitter and service CPU per sample, idle and with a stopped subscriber.
    Loop {
        #[arg(long, default_value_t = 17)]
        nodes: usize,
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
    },
    /// Offline virtual sessions (no network): segment orientation error after heading drift with
    /// and without drift correction, root translation from foot contact (error per distance
    /// walked, foot skate, floor penetration, crouch depth).
    Motion {
        /// Subjects (performer seeds); the figures are given per seed and the worst of them.
        #[arg(long, default_value = "101,202,303,404,505", value_delimiter = ',')]
        seeds: Vec<u64>,
        /// Session length, minutes.
        #[arg(long, default_value_t = 10.0)]
        minutes: f64,
        /// Skeleton frames per second.
        #[arg(long, default_value_t = 100.0)]
        rate: f64,
        /// Heading drift per node, deg/min (each node its own sign).
        #[arg(long, default_value_t = 0.5)]
        drift: f64,
        /// Add magnetic disturbance episodes (10-40 deg steps for 10-40 s, one a minute).
        #[arg(long)]
        disturbance: bool,
        /// Length of the walk with turns, metres.
        #[arg(long, default_value_t = 100.0)]
        walk: f64,
        /// Constant mounting error per node left by the calibration, degrees (random axis).
        #[arg(long, default_value_t = 1.0)]
        mounting_error: f64,
        /// White orientation noise per sample, degrees (per axis).
        #[arg(long, default_value_t = 0.2)]
        noise: f64,
        /// Also print each run's mean error per segment at the end, worst first.
        #[arg(long)]
        per_segment: bool,
        /// Without the service's orientation smoothing (to compare).
        #[arg(long)]
        no_smoothing: bool,
    },
    /// Two prefixes joined by flextrack-bridge export/import over loopback TCP: equality,
    /// added latency, CPU per 1,000 node samples, recovery after kill -9 of either side.
    Bridge {
        #[arg(long, default_value_t = 17)]
        nodes: usize,
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// kill -9 and restarts, alternating exporter and importer.
        #[arg(long, default_value_t = 4)]
        kills: usize,
    },
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn strategy(name: &str) -> anyhow::Result<Strategy> {
    match name {
        "round-robin" => Ok(Strategy::RoundRobin),
        "in-flight" => Ok(Strategy::InFlight),
        "passive" => Ok(Strategy::Passive),
        "sequential" => Ok(Strategy::Sequential),
        "adaptive" => Ok(Strategy::Adaptive),
        other => anyhow::bail!("unknown strategy {other:?}"),
    }
}

fn jain(x: &[f64]) -> f64 {
    let s: f64 = x.iter().sum();
    let s2: f64 = x.iter().map(|v| v * v).sum();
    if s2 == 0.0 {
        0.0
    } else {
        s * s / (x.len() as f64 * s2)
    }
}

fn pct(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((p * (sorted.len() - 1) as f64).round() as usize).min(sorted.len() - 1)]
}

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
    let exchange_s = (2.0 * p.air_time_us + p.proc_delay_us + cycle0_us) / 1e6;
    q * (1.0 / (n as f64 * exchange_s)).min(1000.0)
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
    // Probe the nodes' address pool, not the whole /24 (as a deployment names its DHCP range):
    // on a busy shared medium every probe of an empty address costs air time.
    cfg.scan[0].prefix = if n <= 30 { 27 } else { 26 };
    let svc = InProcessService::start(cfg);
    let ipc = Ipc::new(&u.topics, "bench")?;
    let sub = ipc.node_samples_subscriber()?;
    let stats = ipc.statistics_subscriber()?;
    // Wait until detection has found every node (on a lossy channel a probe and its answer
    // both get through only half the time: that can take a few sweeps), then let the
    // strategy settle (the adaptive window measures for up to 1.2 s after the last change).
    let begun = Instant::now();
    let mut seen = Vec::new();
    let detect_s = loop {
        seen.clear();
        stats.receive_all(Duration::from_millis(200), &mut seen)?;
        if seen.last().is_some_and(|s| s.count as usize >= n) {
            break begun.elapsed().as_secs_f64();
        }
        if begun.elapsed() > DETECT_LIMIT {
            // A strategy that floods a shared medium drowns detection's probes too: measure
            // what it has (the missing nodes count as 0 Hz).
            break f64::INFINITY;
        }
    };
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
fn channel_params(name: &str) -> anyhow::Result<Option<flextrack_sim::channel::ChannelParams>> {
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

fn acquisition(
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

fn latency(
    nodes: usize,
    seconds: f64,
    channel: &str,
    strat: Strategy,
    sensor_hz: f64,
) -> anyhow::Result<serde_json::Value> {
    let params = channel_params(channel)?;
    let sensor = sensor_rate(sensor_hz)?;
    println!(
        "latency: node reply received by the service -> visible to a subscriber in another thread ({nodes} nodes, {}, channel {channel})",
        strat.name()
    );
    println!(
        "{:<10} {:<10} {:>9} {:>9} {:>9} {:>8}",
        "topic", "wakeup", "p50_us", "p99_us", "max_us", "samples"
    );
    let mut rows = Vec::new();
    for mode in ["busy-poll", "waitset"] {
        let u = unique("bench-lat");
        // The time frame carries the sensor's clock: the latency from the sample to the
        // subscriber is measured from it.
        let emu = flextrack_sim::Emulator::start(&flextrack_sim::SimConfig {
            channel: params,
            sensor_rate: sensor,
            frames: vec![FrameType::Time, FrameType::Quaternion],
            ..u.sim(nodes)
        })?;
        let mut cfg = u.service();
        cfg.strategy = strat;
        if params.is_some() {
            // As in `acquisition`: probe the nodes' address pool, not the whole /24.
            cfg.scan[0].prefix = if nodes <= 30 { 27 } else { 26 };
        }
        let svc = InProcessService::start(cfg);
        let ipc = Ipc::new(&u.topics, "bench")?;
        std::thread::sleep(Duration::from_millis(if params.is_some() {
            4000
        } else {
            1500
        }));
        let cal = emu.truth.calibration();
        ipc.send_calibration(&cal.to_request(), Duration::from_secs(2))?
            .context("the service did not answer the calibration")?;
        let sub = ipc.node_samples_subscriber()?;
        let skel = ipc.skeleton_subscriber()?;
        let (mut lat_s, mut lat_k, mut lat_sensor) = (Vec::new(), Vec::new(), Vec::new());
        let start = Instant::now();
        while start.elapsed().as_secs_f64() < seconds {
            if mode == "waitset" {
                sub.wait(Duration::from_millis(5));
            }
            while let Some(b) = sub.try_receive()? {
                let t = now_ns();
                let now_emu = emu.now();
                for s in b.as_slice() {
                    lat_s.push(t.saturating_sub(s.receive_time_ns) as f64 / 1e3);
                    // The sensor's clock counts from the emulator's start (within a day).
                    if s.has(flextrack_shared::payload::sample_flags::HAS_TIME)
                        && !s.has(flextrack_shared::payload::sample_flags::REPEAT)
                    {
                        let sampled = f64::from(s.sensor_time_ms) / 1e3;
                        lat_sensor.push((now_emu - sampled) * 1e6);
                    }
                }
            }
            while let Some(f) = skel.try_receive()? {
                let t = now_ns();
                // Skeleton age: from the newest node sample it contains.
                let newest = f
                    .segments
                    .iter()
                    .filter(|p| p.valid == 1)
                    .map(|p| p.data_age_us)
                    .min()
                    .unwrap_or(0);
                lat_k.push(t.saturating_sub(f.time_ns) as f64 / 1e3 + f64::from(newest));
            }
        }
        for (topic, v) in [
            ("samples", &mut lat_s),
            ("skeleton", &mut lat_k),
            ("sensor->sub", &mut lat_sensor),
        ] {
            v.sort_by(f64::total_cmp);
            let (p50, p99, max) = (
                pct(v, 0.5),
                pct(v, 0.99),
                v.last().copied().unwrap_or(f64::NAN),
            );
            println!(
                "{topic:<10} {mode:<10} {p50:>9.1} {p99:>9.1} {max:>9.1} {:>8}",
                v.len()
            );
            rows.push(json!({"topic": topic, "wakeup": mode, "p50_us": p50, "p99_us": p99, "max_us": max, "samples": v.len()}));
        }
        drop(svc);
        emu.stop();
    }
    Ok(json!({"latency": rows}))
}

/// The JY901 output rate of `hz`, refused unless it is one the sensor has.
fn sensor_rate(hz: f64) -> anyhow::Result<OutputRate> {
    OutputRate::from_hz(hz)
        .with_context(|| format!("--sensor-rate {hz}: the JY901 outputs at 0.2 .. 200 Hz"))
}

fn cpu_ticks(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = s.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    Some(f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?)
}

fn loop_bench(nodes: usize, seconds: f64) -> anyhow::Result<serde_json::Value> {
    println!("query loop (round-robin, 1 ms), service as its own process, {nodes} nodes");
    println!(
        "{:<28} {:>8} {:>8} {:>8} {:>14} {:>10}",
        "condition", "p50_us", "p99_us", "max_us", "cpu_us/sample", "samples/s"
    );
    let u = unique("bench-loop");
    let emu = flextrack_sim::Emulator::start(&u.sim(nodes))?;
    let svc = ChildGuard::spawn(
        Command::new(bin("flextrack-service"))
            .args(u.service_args())
            .args(["--strategy", "round-robin"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let ipc = Ipc::new(&u.topics, "bench")?;
    let stats = ipc.statistics_subscriber()?;
    std::thread::sleep(Duration::from_millis(2000));
    let hz = 100.0; // USER_HZ of /proc/<pid>/stat
    let mut rows = Vec::new();
    let mut measure = |label: &str| -> anyhow::Result<()> {
        while stats.try_receive()?.is_some() {}
        let t0 = cpu_ticks(svc.pid()).unwrap_or(0);
        let mut got = Vec::new();
        let start = Instant::now();
        while start.elapsed().as_secs_f64() < seconds {
            stats.receive_all(Duration::from_millis(100), &mut got)?;
        }
        let t1 = cpu_ticks(svc.pid()).unwrap_or(0);
        let n = got.len().max(1) as f64;
        let p50 = got
            .iter()
            .map(|s| f64::from(s.loop_period_p50_us))
            .sum::<f64>()
            / n;
        let p99 = got
            .iter()
            .map(|s| f64::from(s.loop_period_p99_us))
            .fold(0.0, f64::max);
        let max = got
            .iter()
            .map(|s| f64::from(s.loop_period_max_us))
            .fold(0.0, f64::max);
        let rate = got
            .iter()
            .map(|s| s.nodes().iter().map(|x| f64::from(x.rate_hz)).sum::<f64>())
            .sum::<f64>()
            / n;
        let cpu_us = (t1 - t0) as f64 / hz * 1e6;
        let per_sample = cpu_us / (rate * start.elapsed().as_secs_f64()).max(1.0);
        println!("{label:<28} {p50:>8.0} {p99:>8.0} {max:>8.0} {per_sample:>14.2} {rate:>10.0}");
        rows.push(
            json!({"condition": label, "p50_us": p50, "p99_us": p99, "max_us": max,
                         "cpu_us_per_sample": per_sample, "samples_per_s": rate}),
        );
        Ok(())
    };
    measure("no other subscriber")?;
    let dump = ChildGuard::spawn(
        Command::new(bin("flextrack-dump"))
            .args(["nodes", "--topics", u.topics.prefix()])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    std::thread::sleep(Duration::from_millis(500));
    measure("dump subscriber running")?;
    dump.signal("STOP");
    measure("dump subscriber SIGSTOPped")?;
    dump.signal("CONT");
    drop(dump);
    drop(svc);
    emu.stop();
    Ok(json!({"loop": rows}))
}

fn calibration(
    sessions: usize,
    subjects: usize,
    clips: &std::path::Path,
    per_clip: usize,
) -> anyhow::Result<serde_json::Value> {
    use flextrack_calib::classify::classify;
    use flextrack_calib::model::{GESTURES, Model};
    use flextrack_calib::motion::MotionModel;
    use flextrack_calib_lab::session::{Conditions, simulate};
    use flextrack_shared::body::{BodyModel, Segment};
    let model = Model::default_model()?;
    let motion = MotionModel::default_model()?;
    let (mut pose_rows, mut motion_rows) = (Vec::new(), Vec::new());
    if subjects > 0 {
        pose_rows = flextrack_calib_lab::report::evaluate_pose_table(
            &model,
            subjects,
            7,
            &Segment::ALL,
            None,
        )?;
        println!();
        let clips = clips.is_dir().then_some(clips);
        if clips.is_none() {
            println!("(no clips: run scripts/fetch-clips.sh for the per-clip rows)");
        }
        motion_rows = flextrack_calib_lab::report::evaluate_motion_table(
            &motion,
            &model,
            subjects,
            7,
            &Segment::ALL,
            clips,
            per_clip,
            None,
        )?;
        println!();
    }
    // Decision time of the walk method: features of a 15 s walk and the binding.
    let mut walk_times = Vec::new();
    for k in 0..sessions.min(50) {
        let s = flextrack_calib_lab::motion::simulate_walk(
            flextrack_calib_lab::train::evaluation_seed(99, k),
            &Segment::ALL,
            &flextrack_calib_lab::motion::WalkConditions::default(),
        )?;
        let t0 = Instant::now();
        let a = flextrack_calib::motion::analyse(&s.recording)?;
        let b = flextrack_calib::motion::bind(&motion, &a, &Segment::ALL);
        walk_times.push(t0.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box(b);
    }
    walk_times.sort_by(f64::total_cmp);
    let mut times = Vec::with_capacity(sessions);
    for k in 0..sessions {
        let s = simulate(
            flextrack_calib_lab::train::evaluation_seed(99, k),
            &Segment::ALL,
            &GESTURES,
            &Conditions::default(),
        )?;
        let body = BodyModel::from_height(s.body_height_m);
        let t0 = Instant::now();
        let out = classify(
            &model,
            &Segment::ALL,
            &s.tpose,
            &s.gestures,
            &GESTURES,
            &body,
        )?;
        times.push(t0.elapsed().as_secs_f64() * 1e6);
        std::hint::black_box(out);
    }
    times.sort_by(f64::total_cmp);
    let (p50, p99, max) = (
        pct(&times, 0.5),
        pct(&times, 0.99),
        times.last().copied().unwrap_or(f64::NAN),
    );
    println!(
        "calibration classification, 17 nodes, {} gestures, {sessions} sessions",
        GESTURES.len()
    );
    println!("{:>9} {:>9} {:>9}", "p50_us", "p99_us", "max_us");
    println!("{p50:>9.0} {p99:>9.0} {max:>9.0}");
    let (w50, wmax) = (
        pct(&walk_times, 0.5),
        walk_times.last().copied().unwrap_or(f64::NAN),
    );
    println!(
        "binding from a 15 s walk, 17 nodes, {} sessions: p50 {w50:.0} ms, max {wmax:.0} ms",
        walk_times.len()
    );
    Ok(
        json!({"calibration": {"nodes": 17, "p50_us": p50, "p99_us": p99, "max_us": max,
        "walk_p50_ms": w50, "walk_max_ms": wmax,
        "pose": pose_rows, "motion": motion_rows}}),
    )
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let v = match cli.cmd {
        Cmd::Acquisition {
            nodes,
            strategies,
            channels,
            auto_send_hz,
            seconds,
            sensor_rate,
        } => acquisition(
            &nodes,
            &strategies,
            &channels,
            &auto_send_hz,
            seconds,
            sensor_rate,
        )?,
        Cmd::Latency {
            nodes,
            seconds,
            channel,
            strategy: strat,
            sensor_rate,
        } => latency(nodes, seconds, &channel, strategy(&strat)?, sensor_rate)?,
        Cmd::Loop { nodes, seconds } => loop_bench(nodes, seconds)?,
        Cmd::Motion {
            seeds,
            minutes,
            rate,
            drift,
            disturbance,
            walk,
            mounting_error,
            noise,
            per_segment,
            no_smoothing,
        } => motion::motion(
            (&seeds, per_segment, !no_smoothing),
            minutes,
            rate,
            drift,
            disturbance,
            walk,
            (mounting_error, noise),
        )?,
        Cmd::Bridge {
            nodes,
            seconds,
            kills,
        } => bridge::bridge(nodes, seconds, kills)?,
        Cmd::Calibration {
            sessions,
            subjects,
            clips,
            per_clip,
        } => calibration(sessions, subjects, &clips, per_clip)?,
    };
    if let Some(path) = cli.json {
        std::fs::write(&path, serde_json::to_string_pretty(&v)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

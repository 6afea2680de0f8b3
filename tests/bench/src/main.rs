//! `flextrack-bench`: the figures of the system, each subcommand a table on stdout
//! (`--json FILE` writes them too). Everything runs on loopback with the emulator.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use anyhow::Context;
use clap::{Parser, Subcommand};

mod bridge;
mod motion;
use flextrack_service::Strategy;
use flextrack_shared::body::Segment;
use flextrack_shared::wire::OutputRate;
use std::path::PathBuf;
use std::time::{SystemTime, UNIX_EPOCH};

mod acquisition;
use acquisition::*;
mod latency;
use latency::*;
mod query_loop;
use query_loop::*;
mod calibration;
use calibration::*;
mod actors;
mod cycles;
mod real;
mod slimevr;
mod stream;
mod timeline;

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
    /// Every sensor cycle from every node: cycles delivered per node (worst and mean), lost for
    /// good, recovered, duplicates, latency from the sensor's sample time, CPU of emulator and
    /// service; sensors at 200 Hz with acceleration and quaternion.
    Cycles {
        #[arg(long, default_value = "6,17,34,51", value_delimiter = ',')]
        nodes: Vec<usize>,
        #[arg(
            long,
            default_value = "round-robin,adaptive,ring",
            value_delimiter = ','
        )]
        strategies: Vec<String>,
        /// Channel models: none, wifi, wifi-degraded.
        #[arg(long, default_value = "wifi", value_delimiter = ',')]
        channels: Vec<String>,
        /// Random loss per packet instead of the channel's own (0..1).
        #[arg(long)]
        loss: Option<f64>,
        /// The last K nodes run protocol-1 firmware (the one-byte query only).
        #[arg(long, default_value_t = 0)]
        legacy_nodes: usize,
        /// CPU-bound processes to run beside each row (the figure is the channel's, not the
        /// machine's, if it does not move).
        #[arg(long, default_value_t = 0)]
        busy: usize,
        /// Measuring window per row, seconds.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// The sensors' UART rate (the setup guide's 460800: a cycle's two frames take 0.48 ms
        /// on the line; 1.9 ms at 115200).
        #[arg(long, default_value_t = 460_800)]
        baud: u32,
        /// The sensors also send the time frame (one more frame on the UART; the latency of
        /// protocol-1 samples, which carry no cycle counter, is measured only with it).
        #[arg(long)]
        time_frame: bool,
    },
    /// Skeleton frames on the sensors' timeline: per skeleton delay and seed, the spread of a
    /// frame's segment ages, the orientation error against the performer at the frame's time,
    /// the evenness of the frames' spacing, the frame latency (17 ring nodes, Wi-Fi model,
    /// walking).
    Timeline {
        #[arg(long, default_value_t = 17)]
        nodes: usize,
        /// Measuring window per row, seconds.
        #[arg(long, default_value_t = 8.0)]
        seconds: f64,
        /// Skeleton delays to compare, ms (the service's --skeleton-delay).
        #[arg(long, default_value = "0,10", value_delimiter = ',')]
        delays: Vec<f64>,
        #[arg(long, default_value = "31,32,33", value_delimiter = ',')]
        seeds: Vec<u64>,
    },
    /// SlimeVR trackers as nodes: rotation packets sent and samples delivered, latency from
    /// the service receiving a packet to a subscriber.
    Slimevr {
        #[arg(long, default_value = "8,17", value_delimiter = ',')]
        nodes: Vec<usize>,
        /// Channel models: none, wifi, wifi-degraded.
        /// (The Wi-Fi model is ALOHA-like, fitted to the paper's polled nodes: it overstates
        /// the collisions of 100 Hz pushes from many trackers, which real Wi-Fi's carrier
        /// sense avoids.)
        #[arg(long, default_value = "none", value_delimiter = ',')]
        channels: Vec<String>,
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Instead: 17 JY901 ring nodes with and without a flood at the SlimeVR port.
        #[arg(long)]
        flood: bool,
    },
    /// Real recordings (Xsens MVNX, HuGaDB, flextrack CSV; files or directories): what each
    /// holds, and flextrack's skeleton against the segments Xsens's own solver wrote.
    Real {
        #[arg(required = true)]
        recordings: Vec<PathBuf>,
        /// The sample rate of raw files without time (HuGaDB), Hz.
        #[arg(long)]
        raw_rate: Option<f64>,
        /// The pose the reset assumes at the recording's first still half second: i or t.
        #[arg(long, default_value = "i")]
        pose: String,
        /// Also write every recording read, fused, in flextrack's CSV layout into DIR.
        #[arg(long, value_name = "DIR")]
        write_csv: Option<PathBuf>,
    },
    /// Game-engine streams (VMC, VRChat OSC, Rokoko Studio Live JSON/LZ4): the sender's
    /// encoding time per skeleton frame and the datagram's size, offline.
    Stream {
        #[arg(long, default_value_t = 6000)]
        frames: usize,
        #[arg(long, default_value_t = 51)]
        seed: u64,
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
        /// Actors at once (issue 30): every seed gives each actor a subject of their own (the
        /// emulator's seed per actor), their sessions advanced together frame by frame, each
        /// through their own estimator as the service holds them; figures per actor.
        #[arg(long, default_value_t = 1)]
        actors: usize,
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
    /// A hostile Zenoh peer against flextrack-bridge import: every payload type with
    /// non-physical content, wrong counts and lengths, stale and future sequence numbers and
    /// many distinct bad keys between honest batches; what reached the far side, the
    /// importer's memory, and the latency of the honest batches.
    Hostile {
        /// Honest batches (one round of hostile payloads before each).
        #[arg(long, default_value_t = 2000)]
        batches: u64,
        /// Samples on distinct keys nobody knows.
        #[arg(long, default_value_t = 100_000)]
        bad_keys: u64,
    },
    /// Several performers through the whole pipeline (emulator, Wi-Fi model, 17 nodes each):
    /// the live calibration from one walk, bindings right or wrong per actor and segment, then
    /// each actor's orientation error while they walk, fresh rate per node, service CPU per actor.
    Actors {
        /// Actor counts to run (1 is the one-actor baseline of the same seeds).
        #[arg(long, default_value = "1,2,3", value_delimiter = ',')]
        actors: Vec<usize>,
        /// Seeds (sessions); the figures are per seed.
        #[arg(long, default_value = "11,12,13", value_delimiter = ',')]
        seeds: Vec<u64>,
        /// The walk the calibration records, seconds.
        #[arg(long, default_value_t = 15.0)]
        walk: f64,
        /// Tracking window after the calibration, seconds.
        #[arg(long, default_value_t = 20.0)]
        track: f64,
        /// Calibrate with the poses, one actor after another, instead of from one walk.
        #[arg(long)]
        poses: bool,
        /// Segments each actor wears: once for every actor, or once per actor (a mixed set,
        /// e.g. --segments full --segments upper).
        #[arg(long, default_value = "full")]
        segments: Vec<flextrack_app::List<Segment>>,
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
        "ring" => Ok(Strategy::Ring),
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

fn main() -> std::process::ExitCode {
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // One line, whatever RUST_BACKTRACE says: a bad input is not a crash.
            eprintln!("flextrack-bench: error: {e:#}");
            std::process::ExitCode::from(1)
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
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
        Cmd::Cycles {
            nodes,
            strategies,
            channels,
            loss,
            legacy_nodes,
            busy,
            seconds,
            baud,
            time_frame,
        } => cycles::cycles(
            &nodes,
            &strategies,
            &channels,
            &cycles::Setup {
                loss,
                legacy: legacy_nodes,
                busy,
                seconds,
                baud_bps: baud,
                time_frame,
            },
        )?,
        Cmd::Latency {
            nodes,
            seconds,
            channel,
            strategy: strat,
            sensor_rate,
        } => latency(nodes, seconds, &channel, strategy(&strat)?, sensor_rate)?,
        Cmd::Loop { nodes, seconds } => loop_bench(nodes, seconds)?,
        Cmd::Slimevr {
            nodes,
            channels,
            seconds,
            flood,
        } => {
            if flood {
                slimevr::flood(seconds)?
            } else {
                slimevr::slimevr(&nodes, &channels, seconds)?
            }
        }
        Cmd::Stream { frames, seed } => stream::stream(frames, seed)?,
        Cmd::Real {
            recordings,
            raw_rate,
            pose,
            write_csv,
        } => real::real(
            &recordings,
            raw_rate,
            pose.parse().map_err(anyhow::Error::msg)?,
            write_csv.as_deref(),
        )?,
        Cmd::Timeline {
            nodes,
            seconds,
            delays,
            seeds,
        } => timeline::timeline(nodes, seconds, &delays, &seeds)?,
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
            actors,
        } => motion::motion(
            (&seeds, per_segment, !no_smoothing),
            minutes,
            rate,
            drift,
            disturbance,
            walk,
            (mounting_error, noise),
            actors,
        )?,
        Cmd::Bridge {
            nodes,
            seconds,
            kills,
        } => bridge::bridge(nodes, seconds, kills)?,
        Cmd::Actors {
            actors: counts,
            seeds,
            walk,
            track,
            poses,
            segments,
        } => actors::actors(
            &counts,
            &seeds,
            walk,
            track,
            &actors::How {
                poses,
                wear: segments.into_iter().map(|l| l.0).collect(),
            },
        )?,
        Cmd::Hostile { batches, bad_keys } => {
            let r = flextrack_tests::hostile::hostile_peer("bench-hostile", batches, bad_keys);
            let (p50, p99, max) = (
                pct(&r.latency_us, 0.5),
                pct(&r.latency_us, 0.99),
                r.latency_us.last().copied().unwrap_or(f64::NAN),
            );
            println!("hostile peer against flextrack-bridge import (loopback)");
            println!(
                "{:>8} {:>8} {:>9} {:>9} {:>8} {:>10} {:>10} {:>10} {:>9} {:>9} {:>9} {:>6}",
                "honest",
                "arrived",
                "hostile",
                "bad_keys",
                "invalid",
                "unexpected",
                "rss0_kB",
                "rss1_kB",
                "p50_us",
                "p99_us",
                "max_us",
                "log"
            );
            println!(
                "{:>8} {:>8} {:>9} {:>9} {:>8} {:>10} {:>10} {:>10} {:>9.0} {:>9.0} {:>9.0} {:>6}",
                r.honest_sent,
                r.honest_received,
                r.hostile_sent,
                r.bad_keys_sent,
                r.invalid_seen,
                r.unexpected_seen,
                r.rss_before_kb,
                r.rss_after_kb,
                p50,
                p99,
                max,
                r.log_lines
            );
            serde_json::json!({"hostile": {
                "honest_sent": r.honest_sent, "honest_received": r.honest_received,
                "hostile_sent": r.hostile_sent, "bad_keys": r.bad_keys_sent,
                "invalid_seen": r.invalid_seen, "unexpected_seen": r.unexpected_seen,
                "rss_before_kb": r.rss_before_kb, "rss_after_kb": r.rss_after_kb,
                "latency_p50_us": p50, "latency_p99_us": p99, "latency_max_us": max,
                "log_lines": r.log_lines}})
        }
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

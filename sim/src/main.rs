//! `flextrack-sim`: parses flags and hands over to the library.

use anyhow::Context;
use clap::{Parser, Subcommand};
use flextrack_app::{List, StopFlag, TopicsArg, parse_duration};
use flextrack_shared::body::Segment;
use flextrack_shared::wire::{self, Baud, Decoder, Frame, FrameType, OutputRate};
use flextrack_sim::node::Mode;
use flextrack_sim::performer::Execution;
use flextrack_sim::{Motion, SimConfig, Strapping, parse_node_at};
use std::fmt::Write as _;
use std::io::Write as _;
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Emulated WitMotion JY901 + ESP-12S motion-capture nodes on loopback, worn by a virtual
/// performer. Each node answers a one-byte UDP query with JY901 frames.
#[derive(Parser, Debug)]
#[command(version, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Cmd>,
    #[command(flatten)]
    sim: SimArgs,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Send one query byte to a node (real or emulated) and print the decoded frames.
    Query {
        /// Node address, e.g. 127.0.1.1:9250.
        addr: SocketAddr,
        /// Number of queries.
        #[arg(long, default_value_t = 1)]
        count: usize,
        /// Seconds to wait for each reply.
        #[arg(long, default_value_t = 0.5)]
        timeout: f64,
        /// Ask with the ring query (firmware protocol 2), acknowledging what the previous reply
        /// brought: each reply's cycles are listed with their counters and ages. A protocol-1
        /// node answers it with its latest cycle.
        #[arg(long)]
        ring: bool,
    },
}

#[derive(clap::Args, Debug)]
struct SimArgs {
    /// Number of nodes.
    #[arg(long, default_value_t = 17)]
    nodes: usize,
    /// Address of node 1; node k listens on the k-th address from here (loopback only).
    #[arg(long, default_value = "127.0.1.1")]
    base_addr: Ipv4Addr,
    /// UDP port of every node.
    #[arg(long, default_value_t = 9250)]
    port: u16,
    /// Segments that wear a node: full, upper, lower, or a list such as Pelvis,Head,LeftHand.
    /// With --actors: once for every actor, or once per actor (a mixed set, e.g. --segments
    /// full --segments upper: one node on each segment of the actor's list; --nodes then does
    /// not apply).
    #[arg(long, default_value = "full")]
    segments: Vec<List<Segment>>,
    /// Frames in every reply, in TYPE order: any of time, acc, gyro, angle, mag, quat.
    #[arg(long, default_value = "quat")]
    frames: List<FrameType>,
    /// Motion: idle, walk, wave, calibrate, tpose, upper-limbs, left-leg, right-leg, bow,
    /// left-leg-reach, right-leg-bow, arms-down, a BVH file to play back; or grounded moves
    /// with planted feet, looping:
    /// walk-path[:METRES] (a path with turns from the seed, default 100), crouch[:DEPTH_M],
    /// jump[:FORWARD_M], sit[:SECONDS], turn[:DEGREES], stand[:SECONDS], or a comma-separated
    /// list of them (e.g. walk-path:30,crouch,turn:90,jump,sit); or session[:MINUTES], the
    /// mixed benchmark session (default 10). With --follow-prompts: what the performer does
    /// once the calibration is done (it stands idle until prompted). [default: walk]
    #[arg(long, visible_alias = "activity", value_name = "MOTION")]
    motion: Option<Motion>,
    /// Auto-send at this frequency (Hz) instead of answering queries.
    #[arg(long)]
    auto_send: Option<f64>,
    /// Largest random delay after each auto-send period, milliseconds.
    #[arg(long, default_value_t = 2.0, value_parser = jitter_ms)]
    auto_jitter_ms: f64,
    /// Where auto-sending nodes send (default: whoever last sent them a datagram).
    #[arg(long)]
    target: Option<SocketAddr>,
    /// Seed of the hidden session (body, heading, placement, strapping); random if omitted.
    #[arg(long)]
    seed: Option<u64>,
    /// Body height in metres (random 1.50-2.00 if omitted).
    #[arg(long, value_parser = within(0.5, 2.5, "metres"))]
    height: Option<f64>,
    /// Heading the subject faces, degrees counter-clockwise from north (random if omitted).
    #[arg(long, value_parser = within(-360.0, 360.0, "degrees"))]
    heading: Option<f64>,
    /// Strap every node aligned with its segment instead of at a random rotation.
    #[arg(long)]
    aligned: bool,
    /// Orientation noise per axis, degrees.
    #[arg(long, default_value_t = 0.2, value_parser = within(0.0, 45.0, "degrees"))]
    noise_deg: f64,
    /// Largest yaw drift of a node, degrees per minute.
    #[arg(long, default_value_t = 0.5, value_parser = within(0.0, 360.0, "degrees per minute"))]
    drift_deg_per_min: f64,
    /// This many nodes get a magnetic disturbance episode (heading off by 10-40 deg for
    /// 10-40 s, starting 20-120 s in, a step or a 5 s ramp; written to --truth).
    #[arg(long, default_value_t = 0)]
    magnetic_disturbance: usize,
    /// Standard deviation of a gesture's shape from one execution to the next, degrees.
    #[arg(long, default_value_t = 4.0, value_parser = within(0.0, 60.0, "degrees"))]
    execution_sd_deg: f64,
    /// NODE@SECONDS: node goes silent then (repeatable).
    #[arg(long, value_parser = parse_node_at)]
    drop: Vec<(usize, f64)>,
    /// NODE@SECONDS: node appears then (repeatable; silent before unless dropped earlier).
    #[arg(long, value_parser = parse_node_at)]
    join: Vec<(usize, f64)>,
    /// Radio channel model shared by all nodes: none (plain loopback) or wifi (air time,
    /// collisions, processing delay and loss fitted to the paper's Figure 8).
    #[arg(long, default_value = "none", value_parser = ["none", "wifi"])]
    channel: String,
    /// Channel model: the fixed air time of every packet, µs (wifi default 76; its bytes add
    /// 8 / --channel-phy-mbps µs each, with 64 bytes of headers).
    #[arg(long)]
    channel_overhead_us: Option<f64>,
    /// Channel model: PHY rate, Mbit/s (wifi default 54).
    #[arg(long)]
    channel_phy_mbps: Option<f64>,
    /// Channel model: random loss per packet, 0..1 (wifi default 0.097).
    #[arg(long)]
    channel_loss: Option<f64>,
    /// Channel model: node processing delay, µs (wifi default 100).
    #[arg(long)]
    channel_delay_us: Option<f64>,
    /// Channel model: half-width of the processing-delay jitter, µs (wifi default 25).
    #[arg(long)]
    channel_jitter_us: Option<f64>,
    /// The sensors' output rate at start-up (RRATE): 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100 or 200
    /// Hz. Commands from the service change it as on the real sensor.
    /// (Default 200; with --recording the highest rate the recording supports.)
    #[arg(long, value_parser = sensor_rate)]
    sensor_rate: Option<OutputRate>,
    /// The sensors' UART baud at start-up: 4800 .. 921600. Too slow for the frames and rate,
    /// the link delivers fewer samples, as the real one does.
    #[arg(long, default_value = "460800", value_parser = baud)]
    baud: Baud,
    /// Write each node's serial byte stream to the FIFO DIR/node-K.uart (and read the
    /// commands its ESP forwards from DIR/node-K.cmd) instead of serving UDP: run
    /// firmware/host's flextrack-node-host on each as the node.
    #[arg(long, value_name = "DIR")]
    uart_out: Option<PathBuf>,
    /// With --uart-out: the chance per cycle of garbage bytes, a truncated frame or a bad
    /// checksum before the cycle (0..1).
    #[arg(long, default_value_t = 0.0)]
    uart_garbage: f64,
    /// The last K nodes run protocol-1 firmware (no ring: a ring query is answered as a plain
    /// query with the latest cycle), as nodes not yet updated do.
    #[arg(long, default_value_t = 0, value_name = "K")]
    legacy_nodes: usize,
    /// What the nodes are: jy901 (the paper's nodes, queried) or slimevr (SlimeVR trackers
    /// that push rotation and acceleration at 100 Hz to --slimevr-server).
    #[arg(long, value_enum, default_value_t = NodeProtocol::Jy901)]
    protocol: NodeProtocol,
    /// With --protocol slimevr: where the SlimeVR server listens (loopback only; the real
    /// firmware broadcasts its handshake instead).
    #[arg(long, default_value = "127.0.0.1:6969")]
    slimevr_server: std::net::SocketAddr,
    /// A mixed set: the last K nodes are SlimeVR trackers, the others JY901 nodes (implies
    /// --protocol slimevr for those K).
    #[arg(long, value_name = "K")]
    slimevr_nodes: Option<usize>,
    /// Several performers in one room: each actor wears --nodes nodes on --segments, with a
    /// seed, height and heading of its own; nodes are numbered on across actors (actor 2's
    /// first node is node N+1). --truth names each node's actor.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=3))]
    actors: u8,
    /// Play a real recording as nodes, one per sensor (Xsens MVNX v3/v4, flextrack's CSV
    /// layout, HuGaDB, Xsens MT text; docs/recordings.md): --nodes, --segments and --motion do
    /// not apply; the output rate is the highest JY901 rate the recording supports.
    #[arg(long, value_name = "FILE")]
    recording: Option<PathBuf>,
    /// With --recording: play it once and stop (default: loop).
    #[arg(long, requires = "recording")]
    once: bool,
    /// With --recording: the segment of a sensor the file does not place, LABEL=SEGMENT
    /// (repeatable).
    #[arg(long, value_name = "LABEL=SEGMENT", value_parser = label_segment, requires = "recording")]
    recording_segment: Vec<(String, Segment)>,
    /// With --recording of a raw file without time (HuGaDB): its sample rate, Hz (default 56).
    #[arg(long, value_name = "HZ", requires = "recording")]
    raw_rate: Option<f64>,
    /// Write the hidden ground truth (placement, strapping) as JSON. For tests only.
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Stop after this many seconds.
    #[arg(long, value_parser = parse_duration)]
    duration: Option<Duration>,
    /// The performer obeys flextrack-calib's prompts (reaction 0.5-1.5 s, then the pose), and
    /// when the calibration is done does --motion (default walk): calibrate, then perform.
    #[arg(long)]
    follow_prompts: bool,
    /// For --follow-prompts.
    #[command(flatten)]
    topics: TopicsArg,
    /// Print no status line.
    #[arg(long)]
    quiet: bool,
}

/// A flag value: a finite number from `lo` to `hi`.
fn within(lo: f64, hi: f64, unit: &'static str) -> impl Fn(&str) -> Result<f64, String> + Clone {
    move |s: &str| match s.parse::<f64>() {
        Ok(v) if v.is_finite() && (lo..=hi).contains(&v) => Ok(v),
        _ => Err(format!("{s:?}: expected {unit}, {lo} to {hi}")),
    }
}

fn jitter_ms(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (0.0..=1000.0).contains(&v) => Ok(v),
        _ => Err(format!("{s:?}: expected milliseconds, 0 to 1000")),
    }
}

fn label_segment(s: &str) -> Result<(String, Segment), String> {
    let (l, seg) = s
        .split_once('=')
        .ok_or_else(|| format!("{s:?}: expected LABEL=SEGMENT, e.g. upperLeg=RightUpperLeg"))?;
    Ok((
        l.to_owned(),
        seg.parse::<Segment>().map_err(|e| e.to_string())?,
    ))
}

fn sensor_rate(s: &str) -> Result<OutputRate, String> {
    let hz: f64 = s
        .trim_end_matches("Hz")
        .parse()
        .map_err(|_| format!("{s:?}: expected Hz"))?;
    OutputRate::from_hz(hz).ok_or_else(|| {
        format!("{s:?}: the JY901 outputs at 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100 or 200 Hz")
    })
}

/// `--protocol`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum NodeProtocol {
    Jy901,
    Slimevr,
}

fn baud(s: &str) -> Result<Baud, String> {
    let b: u32 = s
        .parse()
        .map_err(|_| format!("{s:?}: expected a baud rate"))?;
    Baud::from_bits_per_second(b).ok_or_else(|| {
            format!("{s:?}: the JY901 takes 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800 or 921600 baud")
        })
}

fn main() -> ExitCode {
    flextrack_app::main_with("flextrack-sim", |cli: Cli, stop| match cli.command {
        Some(Cmd::Query {
            addr,
            count,
            timeout,
            ring,
        }) => query(addr, count, timeout, ring),
        None => run(cli.sim, stop),
    })
}

fn run(a: SimArgs, stop: StopFlag) -> anyhow::Result<()> {
    let mode = match a.auto_send {
        None => Mode::Query,
        Some(hz) if hz > 0.0 && hz <= 1000.0 => Mode::AutoSend {
            hz,
            jitter: Duration::from_secs_f64(a.auto_jitter_ms.max(0.0) / 1000.0),
            target: a.target,
        },
        Some(hz) => anyhow::bail!("--auto-send {hz}: the frequency must be in (0, 1000] Hz"),
    };
    let channel = if a.channel == "wifi" {
        let mut p = flextrack_sim::channel::ChannelParams::wifi();
        if let Some(v) = a.channel_overhead_us {
            anyhow::ensure!(
                v.is_finite() && (0.0..=10_000.0).contains(&v),
                "--channel-overhead-us {v}: expected 0 to 10000"
            );
            p.overhead_us = v;
        }
        if let Some(v) = a.channel_phy_mbps {
            anyhow::ensure!(
                v.is_finite() && (0.1..=10_000.0).contains(&v),
                "--channel-phy-mbps {v}: expected 0.1 to 10000"
            );
            p.phy_mbps = v;
        }
        if let Some(v) = a.channel_loss {
            anyhow::ensure!(
                (0.0..1.0).contains(&v),
                "--channel-loss {v}: expected 0 to 1"
            );
            p.loss = v;
        }
        if let Some(v) = a.channel_delay_us {
            p.proc_delay_us = v;
        }
        if let Some(v) = a.channel_jitter_us {
            p.proc_jitter_us = v;
        }
        Some(p)
    } else {
        None
    };
    let cfg = SimConfig {
        channel,
        nodes: a.nodes,
        base_addr: a.base_addr,
        port: a.port,
        segments: a.segments[0].0.clone(),
        actor_segments: if a.segments.len() > 1 {
            anyhow::ensure!(
                a.segments.len() == usize::from(a.actors),
                "--segments given {} times for --actors {} (once, or once per actor)",
                a.segments.len(),
                a.actors
            );
            a.segments.iter().map(|l| l.0.clone()).collect()
        } else {
            Vec::new()
        },
        frames: a.frames.0,
        mode,
        motion: if a.follow_prompts {
            Motion::Idle
        } else {
            a.motion.clone().unwrap_or(Motion::Walk)
        },
        after_calibration: a.motion.clone().unwrap_or(Motion::Walk),
        seed: a.seed,
        height_m: a.height,
        heading_deg: a.heading,
        strapping: if a.aligned {
            Strapping::Aligned
        } else {
            Strapping::Random
        },
        noise_deg: a.noise_deg,
        drift_deg_per_min: a.drift_deg_per_min,
        magnetic_disturbance: a.magnetic_disturbance,
        execution: Execution {
            shape_sd_deg: a.execution_sd_deg,
            ..Execution::default()
        },
        drops: a.drop,
        joins: a.join,
        truth: a.truth,
        sensor_rate: a.sensor_rate.unwrap_or(OutputRate::Hz200),
        baud: a.baud,
        uart_out: a.uart_out,
        uart_garbage: a.uart_garbage,
        legacy_nodes: a.legacy_nodes,
        slimevr_server: (a.protocol == NodeProtocol::Slimevr || a.slimevr_nodes.is_some())
            .then_some(a.slimevr_server),
        slimevr_nodes: a.slimevr_nodes,
        recording: None,
        actors: usize::from(a.actors),
    };
    let mut cfg = cfg;
    if let Some(path) = &a.recording {
        let opts = flextrack_recordings::ReadOptions {
            raw_rate_hz: a.raw_rate,
        };
        let rec = flextrack_recordings::read(path, &opts)?;
        eprintln!("flextrack-sim: {}", rec.summary());
        for n in &rec.notes {
            eprintln!("flextrack-sim: note: {n}");
        }
        let p = flextrack_sim::recording::Playback::new(
            rec,
            !a.once,
            &a.recording_segment,
            &cfg.frames,
        )?;
        cfg.sensor_rate = p.output_rate(a.sensor_rate)?;
        for (k, t) in p.tracks().iter().enumerate() {
            if p.derived_gyro(k) && cfg.frames.contains(&FrameType::AngularVelocity) {
                eprintln!(
                    "flextrack-sim: note: sensor {} has no angular velocity in the file: sent as the turn between recorded samples",
                    t.label
                );
            }
        }
        eprintln!(
            "flextrack-sim: playing {} sensors at {} Hz ({})",
            p.tracks().len(),
            cfg.sensor_rate.hz().unwrap_or(0.0),
            if a.once { "once" } else { "looping" }
        );
        cfg.recording = Some(std::sync::Arc::new(p));
    }
    if !(0.0..=1.0).contains(&cfg.uart_garbage) {
        anyhow::bail!(
            "--uart-garbage {}: expected a chance from 0 to 1",
            cfg.uart_garbage
        );
    }
    if let Some(d) = a.duration {
        let stop = stop.clone();
        std::thread::spawn(move || {
            std::thread::sleep(d);
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
        });
    }
    let status = (!a.quiet).then_some(Duration::from_secs(1));
    let topics = a.topics.topics();
    flextrack_sim::run(&cfg, &stop, status, a.follow_prompts.then_some(&topics))?;
    Ok(())
}

fn query(addr: SocketAddr, count: usize, timeout: f64, ring: bool) -> anyhow::Result<()> {
    anyhow::ensure!(
        addr.ip().is_loopback(),
        "{addr}: this tool only queries loopback addresses"
    );
    let socket = UdpSocket::bind("127.0.0.1:0").context("binding a local socket")?;
    socket.set_read_timeout(Some(Duration::from_secs_f64(timeout.max(0.001))))?;
    let mut decoder = Decoder::new();
    let mut buf = [0u8; 1500];
    let mut ack: Option<wire::ring::Ack> = None;
    // Written per reply; a reader that went away (`| head`) ends the tool quietly.
    let mut out = String::new();
    let mut stdout = std::io::stdout();
    let mut flush = |out: &mut String| -> bool {
        let ok = stdout.write_all(out.as_bytes()).is_ok();
        out.clear();
        ok
    };
    for i in 0..count {
        let sent = Instant::now();
        let q = wire::ring::encode_query(ack);
        let bytes: &[u8] = if ring { &q } else { &[0x00] };
        socket.send_to(bytes, addr).context("sending the query")?;
        match socket.recv_from(&mut buf) {
            Ok((n, from)) if ring && buf[..n].starts_with(&wire::ring::REPLY_PREFIX) => {
                let rtt = sent.elapsed();
                match wire::ring::parse_reply(&buf[..n]) {
                    Ok(r) => {
                        let h = r.header;
                        let _ = writeln!(
                            out,
                            "ring reply {i} from {from}: {n} bytes in {:.0} us: boot {:04X}, {} cycles from {}, newest {}, lost {}, node clock {} ms",
                            rtt.as_secs_f64() * 1e6,
                            h.boot,
                            h.count,
                            h.first,
                            h.newest,
                            h.lost,
                            h.now_ms
                        );
                        for c in r.cycles() {
                            let _ = writeln!(out, "  cycle {} (age {} ms)", c.counter, c.age_ms);
                            for f in Decoder::new().feed(c.frames) {
                                print_frame(&mut out, &f);
                            }
                        }
                        if let Some(last) = h.last().or(ack.map(|a| a.counter)) {
                            ack = Some(wire::ring::Ack {
                                boot: h.boot,
                                counter: last,
                            });
                        }
                    }
                    Err(e) => {
                        let _ =
                            writeln!(out, "ring reply {i} from {from}: {n} bytes, refused: {e}");
                    }
                }
            }
            Ok((n, from)) => {
                let rtt = sent.elapsed();
                let hex: Vec<String> = buf[..n].iter().map(|b| format!("{b:02X}")).collect();
                let _ = writeln!(
                    out,
                    "reply {i} from {from}: {n} bytes in {:.0} us: {}",
                    rtt.as_secs_f64() * 1e6,
                    hex.join(" ")
                );
                for f in decoder.feed(&buf[..n]) {
                    print_frame(&mut out, &f);
                }
            }
            Err(e) => {
                let _ = writeln!(out, "query {i}: no reply within {timeout} s ({e})");
            }
        }
        if !flush(&mut out) {
            return Ok(());
        }
    }
    let s = decoder.stats();
    let _ = writeln!(
        out,
        "decoded {} frames, {} bad checksums, {} unknown types, {} bytes skipped",
        s.frames, s.bad_checksum, s.unknown_type, s.skipped_bytes
    );
    flush(&mut out);
    Ok(())
}

fn print_frame(out: &mut String, f: &Frame) {
    if let Some(q) = f.as_quaternion_wxyz() {
        let _ = writeln!(
            out,
            "  0x59 quaternion  w {:+.4} x {:+.4} y {:+.4} z {:+.4}",
            q[0], q[1], q[2], q[3]
        );
    } else if let Some(a) = f.as_acceleration_g() {
        let _ = writeln!(
            out,
            "  0x51 acceleration {:+.3} {:+.3} {:+.3} g",
            a[0], a[1], a[2]
        );
    } else if let Some(w) = f.as_angular_velocity_dps() {
        let _ = writeln!(
            out,
            "  0x52 angular velocity {:+.1} {:+.1} {:+.1} deg/s",
            w[0], w[1], w[2]
        );
    } else if let Some(e) = f.as_angle_deg() {
        let _ = writeln!(
            out,
            "  0x53 angle roll {:+.2} pitch {:+.2} yaw {:+.2} deg",
            e[0], e[1], e[2]
        );
    } else {
        let _ = writeln!(out, "  0x{:02X} {:?}", f.frame_type() as u8, f);
    }
}

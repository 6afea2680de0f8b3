//! `flextrack-sim`: emulated JY901 + ESP-12S nodes on loopback, worn by a virtual performer.
//!
//! [`Emulator::start`] binds one UDP socket per node (default `127.0.1.1:9250`,
//! `127.0.1.2:9250`, ...), draws the hidden session (body height, heading, which node sits on
//! which segment, how each is strapped) from the seed, and serves queries until stopped. The
//! hidden session is available as [`Truth`] for tests and benchmarks only.

pub mod channel;
pub mod clip;
pub mod follow;
pub mod node;
pub mod performer;
pub mod uart;

use clip::Clip;
use flextrack_bvh::Bvh;
use flextrack_shared::body::{BodyModel, Segment};
use flextrack_shared::math::{Rotation, quat_to_wxyz};
use flextrack_shared::pose::Gesture;
use flextrack_shared::wire::{Baud, FrameType, OutputRate};
use node::{Mode, Node, NodeSpec, Presence, SensorModel};
use performer::{Activity, Execution, Performer, script_calibration};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Why the emulator could not start or run.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("{what}: {source}")]
    Io {
        what: String,
        source: std::io::Error,
    },
    /// A setting the emulator cannot run with; the message names it.
    #[error("{0}")]
    Config(String),
    #[error(
        "{addr} is not a loopback address: the emulator only listens on and sends to 127.0.0.0/8"
    )]
    NotLoopback { addr: std::net::SocketAddr },
    #[error("{}: {source}", path.display())]
    Bvh {
        path: PathBuf,
        source: flextrack_bvh::BvhError,
    },
    #[error("mapping {} onto the 17 segments: {source}", path.display())]
    Clip {
        path: PathBuf,
        source: clip::ClipError,
    },
    #[error("{}: {source}", path.display())]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error(transparent)]
    Ipc(#[from] flextrack_ipc::IpcError),
    /// A file named on the command line that could not be read.
    #[error("{what} {source}")]
    Input {
        what: &'static str,
        source: flextrack_app::InputError,
    },
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> SimError {
    let what = what.into();
    move |source| SimError::Io { what, source }
}

/// What the performer does.
#[derive(Debug, Clone, PartialEq)]
pub enum Motion {
    /// Hold one gesture (with sway).
    Hold(Gesture),
    Idle,
    /// Walk a circle (the feet slide; see [`Move::WalkPath`] for planted feet).
    Walk,
    Wave,
    /// T-pose, the calibration gestures, then walking.
    Calibrate,
    /// Play a BVH file, looping.
    Bvh(PathBuf),
    /// Grounded moves played one after the other, looping (each pass starting where the last
    /// ended): `walk-path`, `crouch`, `jump`, `sit`, `turn`, `stand`, or a comma-separated list
    /// such as `walk-path:30,crouch,turn:90,jump:0.4,sit,stand:3`.
    Script(Vec<Move>),
    /// `session[:MINUTES]`: the mixed benchmark session of [`Performer::session_script`]
    /// (walking paths, turns, crouches, jumps, sitting, standing), then standing still.
    Session {
        minutes: f64,
    },
}

/// One grounded move of a [`Motion::Script`], as written on the command line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Move {
    /// `walk-path[:METRES]`: walk a path of straight legs and turns drawn from the seed
    /// (default 100 m).
    WalkPath { metres: f64 },
    /// `turn[:DEGREES]`: turn on the spot, positive to the left (default 180).
    Turn { degrees: f64 },
    /// `crouch[:METRES]`: squat, the pelvis this much lower (default: 0.40-0.60 m from the
    /// seed).
    Crouch { depth_m: Option<f64> },
    /// `jump[:METRES]`: jump in place or this far forward (0-1 m).
    Jump { distance_m: f64 },
    /// `sit[:SECONDS]`: sit on a chair this long (default 2.5-4 s from the seed).
    Sit { seconds: Option<f64> },
    /// `stand[:SECONDS]`: stand on planted feet (default 3 s).
    Stand { seconds: f64 },
}

impl Move {
    /// The move for one `NAME[:VALUE]` item; `None` when `NAME` is not a move.
    fn parse(item: &str) -> Option<Result<Move, String>> {
        let (name, value) = match item.split_once(':') {
            Some((n, v)) => (n.trim(), Some(v.trim())),
            None => (item.trim(), None),
        };
        let number = |lo: f64, hi: f64, unit: &str| -> Result<Option<f64>, String> {
            let Some(v) = value else { return Ok(None) };
            match v.trim_end_matches(['m', 's']).parse::<f64>() {
                Ok(x) if x.is_finite() && (lo..=hi).contains(&x) => Ok(Some(x)),
                _ => Err(format!(
                    "{item:?}: expected {name}:{unit} from {lo} to {hi}"
                )),
            }
        };
        Some(match name {
            "walk-path" | "walkpath" | "path" => {
                number(1.0, 10_000.0, "METRES").map(|m| Move::WalkPath {
                    metres: m.unwrap_or(100.0),
                })
            }
            "turn" => number(-720.0, 720.0, "DEGREES").map(|d| Move::Turn {
                degrees: d.unwrap_or(180.0),
            }),
            "crouch" | "squat" => number(0.05, 0.9, "METRES").map(|d| Move::Crouch { depth_m: d }),
            "jump" => number(0.0, 1.0, "METRES").map(|d| Move::Jump {
                distance_m: d.unwrap_or(0.0),
            }),
            "sit" => number(0.0, 600.0, "SECONDS").map(|s| Move::Sit { seconds: s }),
            "stand" => number(0.0, 86_400.0, "SECONDS").map(|s| Move::Stand {
                seconds: s.unwrap_or(3.0),
            }),
            _ => return None,
        })
    }

    /// The activity for this move (drawing what the move leaves open from the performer's
    /// random stream) and, for a stand, its seconds.
    pub fn activity(&self, p: &Performer) -> (Activity, f64) {
        match *self {
            Move::WalkPath { metres } => (p.walk_path(metres), 0.0),
            Move::Turn { degrees } => (p.turn(degrees), 0.0),
            Move::Crouch { depth_m } => {
                (depth_m.map_or_else(|| p.crouch(), |d| p.crouch_to(d)), 0.0)
            }
            Move::Jump { distance_m } if distance_m > 0.0 => (p.jump_with(0.2, distance_m), 0.0),
            Move::Jump { .. } => (p.jump(), 0.0),
            Move::Sit { seconds } => (seconds.map_or_else(|| p.sit(), |s| p.sit_for(s)), 0.0),
            Move::Stand { seconds } => (Activity::Stand, seconds),
        }
    }
}

impl std::str::FromStr for Motion {
    type Err = String;

    fn from_str(s: &str) -> Result<Motion, String> {
        const NAMES: &str = "idle, walk, wave, calibrate, tpose, upper-limbs, left-leg, right-leg, \
            bow, left-leg-reach, right-leg-bow, arms-down, walk-path[:M], crouch[:M], jump[:M], \
            sit[:S], turn[:DEG], stand[:S], session[:MIN], a comma-separated list of the grounded \
            ones, or a .bvh file";
        let t = s.trim();
        if let Some(rest) = t.strip_prefix("session") {
            let minutes = match rest.strip_prefix(':') {
                None if rest.is_empty() => 10.0,
                Some(m) => match m.trim().trim_end_matches("min").parse::<f64>() {
                    Ok(v) if v.is_finite() && (0.1..=1440.0).contains(&v) => v,
                    _ => return Err(format!("{s:?}: expected session:MINUTES, 0.1 to 1440")),
                },
                None => return Err(format!("unknown motion {s:?}: use {NAMES}")),
            };
            return Ok(Motion::Session { minutes });
        }
        let items: Vec<&str> = t.split(',').map(str::trim).collect();
        if items.len() > 1 || Move::parse(t).is_some() {
            let mut moves = Vec::with_capacity(items.len());
            for item in items {
                match Move::parse(item) {
                    Some(m) => moves.push(m?),
                    None => {
                        return Err(format!(
                            "{item:?} in {s:?}: a list holds walk-path[:M], crouch[:M], \
                             jump[:M], sit[:S], turn[:DEG] and stand[:S]"
                        ));
                    }
                }
            }
            return Ok(Motion::Script(moves));
        }
        Ok(match t {
            "idle" => Motion::Idle,
            "walk" => Motion::Walk,
            "wave" => Motion::Wave,
            "calibrate" => Motion::Calibrate,
            "tpose" | "t-pose" => Motion::Hold(Gesture::TPose),
            f if f.to_ascii_lowercase().ends_with(".bvh") => Motion::Bvh(PathBuf::from(f)),
            g => Motion::Hold(
                g.parse()
                    .map_err(|_| format!("unknown motion {g:?}: use {NAMES}"))?,
            ),
        })
    }
}

/// How nodes are strapped on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Strapping {
    /// Any rotation, uniformly drawn per node.
    #[default]
    Random,
    /// Board axes aligned with the segment axes.
    Aligned,
}

/// Everything the emulator needs to know.
#[derive(Debug, Clone)]
pub struct SimConfig {
    pub nodes: usize,
    /// Address of node 1; node k gets the k-th address after it... (last octet + k - 1).
    pub base_addr: Ipv4Addr,
    pub port: u16,
    /// Segments that wear a node.
    pub segments: Vec<Segment>,
    /// Frames each reply carries.
    pub frames: Vec<FrameType>,
    pub mode: Mode,
    pub motion: Motion,
    /// Seed of the hidden session; random when `None`.
    pub seed: Option<u64>,
    pub height_m: Option<f64>,
    pub heading_deg: Option<f64>,
    pub strapping: Strapping,
    /// Orientation noise per axis, degrees.
    pub noise_deg: f64,
    /// Largest yaw drift, degrees per minute (each node draws its own within +-this).
    pub drift_deg_per_min: f64,
    /// This many nodes (drawn from the seed) each get one magnetic disturbance episode: the
    /// heading off by 10-40 deg for 10-40 s, starting 20-120 s in, as a step or a 5 s ramp.
    pub magnetic_disturbance: usize,
    pub execution: Execution,
    /// `(node number, seconds)`: the node goes silent at that time.
    pub drops: Vec<(usize, f64)>,
    /// `(node number, seconds)`: the node comes (back) at that time; silent before if it has no
    /// earlier drop.
    pub joins: Vec<(usize, f64)>,
    pub truth: Option<PathBuf>,
    /// The shared radio medium model (`--channel wifi`); `None` is plain loopback.
    pub channel: Option<channel::ChannelParams>,
    /// The sensors' output rate at start-up (RRATE), as the setup guide configures it.
    pub sensor_rate: OutputRate,
    /// The sensors' UART baud at start-up (BAUD).
    pub baud: Baud,
    /// Instead of serving UDP, write each node's serial byte stream to the FIFO
    /// `DIR/node-K.uart` (paced in real time) and read the commands the node's ESP forwards
    /// from `DIR/node-K.cmd`: the host build of the firmware is then the node.
    pub uart_out: Option<PathBuf>,
    /// `--uart-out`: the chance per cycle of garbage, a truncated frame or a bad checksum
    /// before the cycle's frames (what a noisy serial line delivers).
    pub uart_garbage: f64,
    /// With [`Emulator::follow_prompts`]: what the performer does once the calibration is done
    /// (the tool's final prompt, or its prompts stopped): walk by default, or play a clip, a
    /// script...
    pub after_calibration: Motion,
}

impl Default for SimConfig {
    fn default() -> SimConfig {
        SimConfig {
            nodes: 17,
            base_addr: Ipv4Addr::new(127, 0, 1, 1),
            port: 9250,
            segments: Segment::ALL.to_vec(),
            frames: vec![FrameType::Quaternion],
            mode: Mode::Query,
            motion: Motion::Walk,
            seed: None,
            height_m: None,
            heading_deg: None,
            strapping: Strapping::Random,
            noise_deg: 0.2,
            drift_deg_per_min: 0.5,
            magnetic_disturbance: 0,
            execution: Execution::default(),
            drops: Vec::new(),
            joins: Vec::new(),
            truth: None,
            channel: None,
            sensor_rate: OutputRate::Hz200,
            baud: Baud::B115200,
            uart_out: None,
            uart_garbage: 0.0,
            after_calibration: Motion::Walk,
        }
    }
}

/// The hidden ground truth of a session. Only tests and benchmarks read it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    pub seed: u64,
    pub body_height_m: f64,
    pub heading_deg: f64,
    pub nodes: Vec<TruthNode>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthNode {
    pub number: usize,
    /// `"127.0.1.3:9250"`.
    pub address: String,
    pub segment: Segment,
    /// `segment_from_sensor`, w, x, y, z.
    pub strapping_wxyz: [f64; 4],
    pub drift_deg_per_min: f64,
    /// The node's magnetic disturbance episode, if it has one.
    #[serde(default)]
    pub disturbance: Option<node::Disturbance>,
}

impl Truth {
    pub fn load(path: &Path) -> Result<Truth, SimError> {
        let text = flextrack_app::read_input_to_string(path, flextrack_app::limits::SMALL_TEXT)
            .map_err(|source| SimError::Input {
                what: "truth file",
                source,
            })?;
        serde_json::from_str(&text).map_err(|source| SimError::Json {
            path: path.to_owned(),
            source,
        })
    }

    /// The calibration a perfect calibration tool would find (true bindings and strapping).
    /// For tests and benchmarks that need a calibration without running the procedure.
    ///
    /// # Panics
    /// When the truth file was edited into something that is not a calibration (tests only).
    #[allow(clippy::expect_used)]
    pub fn calibration(&self) -> flextrack_shared::calibration::Calibration {
        use flextrack_shared::calibration::{Calibration, NodeBinding};
        let bindings = self
            .nodes
            .iter()
            .filter_map(|n| {
                let addr: SocketAddrV4 = n.address.parse().ok()?;
                Some(NodeBinding {
                    node: addr.into(),
                    segment: n.segment,
                    segment_from_sensor: flextrack_shared::math::quat_from_wxyz(n.strapping_wxyz),
                })
            })
            .collect();
        Calibration::new(1, self.body_height_m, self.heading_deg, "truth", bindings)
            .expect("the emulator's truth is a valid calibration")
    }

    pub fn segment_of(&self, addr: &str) -> Option<Segment> {
        self.nodes
            .iter()
            .find(|n| n.address == addr)
            .map(|n| n.segment)
    }
}

/// Address of node `number` (1-based).
pub fn node_address(base: Ipv4Addr, port: u16, number: usize) -> Result<SocketAddrV4, SimError> {
    let ip = u32::from(base)
        .checked_add((number as u32).saturating_sub(1))
        .map(Ipv4Addr::from)
        .ok_or_else(|| SimError::Config(format!("node {number} has no address after {base}")))?;
    let addr = SocketAddrV4::new(ip, port);
    require_loopback(addr.into())?;
    Ok(addr)
}

/// Refuses any address outside 127.0.0.0/8: the emulator's traffic stays on this machine.
pub fn require_loopback(addr: std::net::SocketAddr) -> Result<(), SimError> {
    if addr.ip().is_loopback() {
        Ok(())
    } else {
        Err(SimError::NotLoopback { addr })
    }
}

/// Draws the hidden session from the seed: body, heading (radians), and every node with its
/// segment, strapping, drift and presence.
pub fn draw_session(
    cfg: &SimConfig,
    seed: u64,
) -> Result<(BodyModel, f64, Vec<NodeSpec>), SimError> {
    if cfg.nodes == 0 {
        return Err(SimError::Config("--nodes must be at least 1".into()));
    }
    if cfg.segments.is_empty() {
        return Err(SimError::Config("no segments to place nodes on".into()));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let height = cfg.height_m.unwrap_or_else(|| rng.random_range(1.50..2.00));
    if !(0.5..=2.5).contains(&height) {
        return Err(SimError::Config(format!(
            "body height {height} m is outside 0.5..2.5 m"
        )));
    }
    let heading = cfg
        .heading_deg
        .map(f64::to_radians)
        .unwrap_or_else(|| rng.random_range(-std::f64::consts::PI..std::f64::consts::PI));
    // Placement: one node per declared segment (in a random order); with more nodes than
    // segments the extra ones ride along on random segments; with fewer, the first segments in
    // id order are worn.
    let mut worn: Vec<Segment> = cfg.segments.clone();
    worn.sort();
    worn.dedup();
    worn.truncate(cfg.nodes);
    while worn.len() < cfg.nodes {
        let s = cfg.segments[rng.random_range(0..cfg.segments.len())];
        worn.push(s);
    }
    worn.shuffle(&mut rng);
    let mut specs = Vec::with_capacity(cfg.nodes);
    for (i, seg) in worn.into_iter().enumerate() {
        let number = i + 1;
        let strap = match cfg.strapping {
            Strapping::Aligned => Rotation::identity(),
            Strapping::Random => random_rotation(&mut rng),
        };
        let drift = rng.random_range(-1.0..=1.0) * cfg.drift_deg_per_min;
        let mut changes: Vec<(f64, bool)> = Vec::new();
        for &(n, t) in &cfg.drops {
            if n == number {
                changes.push((t, false));
            }
        }
        for &(n, t) in &cfg.joins {
            if n == number {
                changes.push((t, true));
            }
        }
        changes.sort_by(|a, b| a.0.total_cmp(&b.0));
        specs.push(NodeSpec {
            number,
            addr: node_address(cfg.base_addr, cfg.port, number)?,
            model: SensorModel {
                segment: seg,
                segment_from_sensor: strap,
                drift_rad_per_s: drift.to_radians() / 60.0,
                noise_rad: cfg.noise_deg.to_radians(),
                disturbance: None,
            },
            presence: Presence { changes },
        });
    }
    // Magnetic disturbance from a stream of its own, so that the rest of the session is the
    // same with or without it.
    let mut mrng = ChaCha8Rng::seed_from_u64(seed ^ 0x4D41_474E_4554);
    let mut order: Vec<usize> = (0..specs.len()).collect();
    order.shuffle(&mut mrng);
    for &k in order.iter().take(cfg.magnetic_disturbance) {
        let start_s = mrng.random_range(20.0..120.0);
        let sign = if mrng.random_bool(0.5) { 1.0 } else { -1.0 };
        specs[k].model.disturbance = Some(node::Disturbance {
            start_s,
            end_s: start_s + mrng.random_range(10.0..40.0),
            size_rad: sign * mrng.random_range(10f64..40.0).to_radians(),
            ramp_s: if mrng.random_bool(0.5) { 0.2 } else { 5.0 },
        });
    }
    Ok((BodyModel::from_height(height), heading, specs))
}

/// A uniformly distributed rotation (Shoemake's method).
pub fn random_rotation(rng: &mut impl Rng) -> Rotation {
    let (u1, u2, u3): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
    let tau = std::f64::consts::TAU;
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let q = nalgebra::Quaternion::new(
        b * (tau * u3).cos(),
        a * (tau * u2).sin(),
        a * (tau * u2).cos(),
        b * (tau * u3).sin(),
    );
    Rotation::from_quaternion(q)
}

/// A running emulator.
pub struct Emulator {
    pub truth: Truth,
    /// The shared medium, when the channel model is on.
    pub medium: Option<Arc<channel::Medium>>,
    pub performer: Arc<Performer>,
    pub nodes: Vec<Arc<Node>>,
    /// With `--uart-out`: each node's serial link, in node order.
    pub uart_links: Vec<Arc<uart::Link>>,
    pub epoch: Instant,
    /// What follows a calibration in follow mode ([`SimConfig::after_calibration`]).
    after_calibration: Motion,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl Emulator {
    /// Binds every node's socket and starts serving.
    /// Refuses (`SimError::NotLoopback`) any node address or target outside 127.0.0.0/8.
    pub fn start(cfg: &SimConfig) -> Result<Emulator, SimError> {
        require_loopback(SocketAddrV4::new(cfg.base_addr, cfg.port).into())?;
        if let Mode::AutoSend {
            target: Some(t), ..
        } = cfg.mode
        {
            require_loopback(t)?;
        }
        let seed = cfg.seed.unwrap_or_else(rand::random);
        let (body, heading, specs) = draw_session(cfg, seed)?;
        let truth = Truth {
            seed,
            body_height_m: body.height_m,
            heading_deg: heading.to_degrees(),
            nodes: specs
                .iter()
                .map(|s| TruthNode {
                    number: s.number,
                    address: s.addr.to_string(),
                    segment: s.model.segment,
                    strapping_wxyz: quat_to_wxyz(&s.model.segment_from_sensor),
                    drift_deg_per_min: s.model.drift_rad_per_s.to_degrees() * 60.0,
                    disturbance: s.model.disturbance,
                })
                .collect(),
        };
        let performer = Arc::new(Performer::new(
            body.clone(),
            heading,
            cfg.execution,
            ChaCha8Rng::seed_from_u64(seed ^ 0x005E_ED0F_BEEF),
        ));
        let plan = Plan::new(&cfg.motion, &body)?;
        script_motion(&performer, &plan);
        if let Some(path) = &cfg.truth {
            let text = serde_json::to_string_pretty(&truth).unwrap_or_default();
            flextrack_app::write_atomic(path, text.as_bytes())
                .map_err(io(format!("writing truth file {}", path.display())))?;
        }
        let epoch = Instant::now();
        let stop = Arc::new(AtomicBool::new(false));
        let medium = cfg.channel.map(|p| Arc::new(channel::Medium::new(p, seed)));
        let mut nodes = Vec::new();
        let mut sockets = Vec::new();
        for spec in specs {
            // With --uart-out the host firmware owns the node's address.
            let socket = match cfg.uart_out {
                Some(_) => None,
                None => Some(UdpSocket::bind(spec.addr).map_err(io(format!(
                    "binding node {} to {} (is another emulator running?)",
                    spec.number, spec.addr
                )))?),
            };
            let rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(spec.number as u64 * 7919));
            let mut node = Node::new(
                spec,
                performer.clone(),
                epoch,
                &cfg.frames,
                cfg.sensor_rate,
                cfg.baud,
                rng,
            );
            node.channel = medium.clone();
            nodes.push(Arc::new(node));
            sockets.push(socket);
        }
        let uart_links = match &cfg.uart_out {
            Some(dir) => nodes
                .iter()
                .map(|n| uart::Link::create(dir, n.spec.number).map(Arc::new))
                .collect::<Result<Vec<_>, _>>()?,
            None => Vec::new(),
        };
        let mut threads = Vec::new();
        let mut links = uart_links.clone().into_iter();
        for (node, socket) in nodes.iter().zip(sockets) {
            let node = node.clone();
            let stop = stop.clone();
            let mode = cfg.mode;
            let job: Box<dyn FnOnce() + Send> = match socket {
                Some(socket) => Box::new(move || node.serve(&socket, mode, &stop)),
                None => {
                    let link = links
                        .next()
                        .ok_or_else(|| SimError::Config("internal: a UART link per node".into()))?;
                    let garbage = cfg.uart_garbage;
                    let rng = ChaCha8Rng::seed_from_u64(seed ^ (node.spec.number as u64) << 32);
                    Box::new(move || link.serve(&node, garbage, rng, &stop))
                }
            };
            let t = std::thread::Builder::new()
                .name(format!("node-{}", nodes.len()))
                .spawn(job)
                .map_err(io("spawning a node thread"))?;
            threads.push(t);
        }
        Ok(Emulator {
            truth,
            medium,
            performer,
            nodes,
            uart_links,
            epoch,
            after_calibration: cfg.after_calibration.clone(),
            stop,
            threads,
        })
    }

    /// Makes the performer follow the calibration tool's prompts on `topics` (in a thread that
    /// ends with the emulator); when the calibration is done it does
    /// [`SimConfig::after_calibration`] (a BVH file named there is read now).
    pub fn follow_prompts(
        &mut self,
        topics: &flextrack_shared::payload::Topics,
        reactions: follow::Reactions,
    ) -> Result<(), SimError> {
        let plan = Plan::new(&self.after_calibration, &self.performer.body)?;
        let finale = move |p: &Performer, at: f64| schedule_after(p, &plan, at);
        let (topics, performer, epoch, stop, seed) = (
            topics.clone(),
            self.performer.clone(),
            self.epoch,
            self.stop.clone(),
            self.truth.seed,
        );
        // Open the subscription before returning, so that no prompt is missed.
        let (tx, rx) = std::sync::mpsc::channel();
        let t = std::thread::Builder::new()
            .name("follow-prompts".into())
            .spawn(move || {
                let r = follow::follow(
                    &topics,
                    performer,
                    epoch,
                    reactions,
                    seed,
                    &stop,
                    Some(tx),
                    &finale,
                );
                if let Err(e) = r {
                    tracing::error!("following prompts: {e}");
                }
            })
            .map_err(io("spawning the prompt follower"))?;
        let _ = rx.recv_timeout(Duration::from_secs(5));
        self.threads.push(t);
        Ok(())
    }

    /// Seconds since the nodes started.
    pub fn now(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    /// Stops every node and waits for their threads.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// A motion with its file read and checked: ready to go on a timeline (now or after a
/// calibration).
#[derive(Debug, Clone)]
enum Plan {
    Motion(Motion),
    Clip(Arc<Clip>),
}

impl Plan {
    fn new(motion: &Motion, body: &BodyModel) -> Result<Plan, SimError> {
        let Motion::Bvh(path) = motion else {
            return Ok(Plan::Motion(motion.clone()));
        };
        let text = flextrack_app::read_input_to_string(path, flextrack_app::limits::BVH).map_err(
            |source| SimError::Input {
                what: "BVH clip",
                source,
            },
        )?;
        let (bvh, note) = Bvh::parse_lenient(&text).map_err(|source| SimError::Bvh {
            path: path.clone(),
            source,
        })?;
        if let Some(note) = note {
            tracing::warn!("{}: {note}", path.display());
        }
        let name = path
            .file_name()
            .map_or("clip".into(), |n| n.to_string_lossy().into_owned());
        let clip = Clip::from_bvh(&bvh, &name, body).map_err(|source| SimError::Clip {
            path: path.clone(),
            source,
        })?;
        if !clip.unmapped.is_empty() {
            let names: Vec<&str> = clip.unmapped.iter().map(|s| s.name()).collect();
            tracing::warn!(
                "{}: read as {}; no joint for {} of the 17 segments ({}): they follow their parents",
                path.display(),
                clip.naming,
                names.len(),
                names.join(", ")
            );
        }
        if clip.in_place {
            tracing::warn!(
                "{}: has no root translation channels: it plays in place",
                path.display()
            );
        }
        Ok(Plan::Clip(Arc::new(clip)))
    }

    /// The one activity the plan plays, if it is one.
    fn activity(&self, p: &Performer) -> Option<Activity> {
        Some(match self {
            Plan::Clip(c) => Activity::Clip(c.clone()),
            Plan::Motion(m) => match m {
                Motion::Hold(g) => p.hold(*g),
                Motion::Idle => Activity::Idle,
                Motion::Walk => Activity::Walk,
                Motion::Wave => Activity::Wave,
                Motion::Calibrate | Motion::Bvh(_) => return None,
                Motion::Script(moves) => {
                    let items = moves.iter().map(|m| m.activity(p)).collect();
                    p.script(items, true).unwrap_or(Activity::Stand)
                }
                Motion::Session { minutes } => p.session_script(*minutes),
            },
        })
    }
}

/// Puts the motion on the performer's timeline at the start: free motions after half a second
/// of idling, clips and grounded motions from the first instant.
fn script_motion(p: &Performer, plan: &Plan) {
    match plan {
        Plan::Motion(Motion::Idle) => {}
        Plan::Motion(Motion::Calibrate) => {
            script_calibration(p, &Gesture::FULL_BODY, 1.0);
        }
        Plan::Motion(Motion::Hold(_) | Motion::Walk | Motion::Wave) => {
            if let Some(a) = plan.activity(p) {
                p.push(0.5, a, 1.0, 0.0);
            }
        }
        _ => {
            if let Some(a) = plan.activity(p) {
                p.push(0.0, a, 0.0, 0.0);
            }
        }
    }
}

/// Puts the motion on the timeline at `at` seconds, blending in over a second.
fn schedule_after(p: &Performer, plan: &Plan, at: f64) {
    match plan {
        Plan::Motion(Motion::Calibrate) => {
            script_calibration(p, &Gesture::FULL_BODY, at);
        }
        _ => {
            if let Some(a) = plan.activity(p) {
                p.push(at, a, 1.0, 0.0);
            }
        }
    }
}

/// Parses `NODE@SECONDS`.
pub fn parse_node_at(s: &str) -> Result<(usize, f64), String> {
    let (n, t) = s
        .split_once('@')
        .ok_or_else(|| format!("{s:?}: expected NODE@SECONDS, e.g. 5@3.5"))?;
    let n: usize = n
        .trim()
        .parse()
        .map_err(|_| format!("{s:?}: node number {n:?} is not a positive integer"))?;
    let t: f64 = t
        .trim()
        .trim_end_matches('s')
        .parse()
        .map_err(|_| format!("{s:?}: time {t:?} is not a number of seconds"))?;
    if n == 0 || t.is_nan() || t < 0.0 {
        return Err(format!("{s:?}: nodes count from 1 and times from 0"));
    }
    Ok((n, t))
}

/// Runs the emulator until `stop` is set, printing a status line every `status` interval.
pub fn run(
    cfg: &SimConfig,
    stop: &AtomicBool,
    status: Option<Duration>,
    follow_prompts: Option<&flextrack_shared::payload::Topics>,
) -> Result<(), SimError> {
    let mut emu = Emulator::start(cfg)?;
    if let Some(topics) = follow_prompts {
        emu.follow_prompts(topics, follow::Reactions::default())?;
        eprintln!(
            "flextrack-sim: the performer follows the calibration prompts on {}, then: {:?}",
            topics.calibration_prompts(),
            cfg.after_calibration
        );
    }
    let first = emu
        .nodes
        .first()
        .map(|n| n.spec.addr.to_string())
        .unwrap_or_default();
    let last = emu
        .nodes
        .last()
        .map(|n| n.spec.addr.to_string())
        .unwrap_or_default();
    eprintln!(
        "flextrack-sim: {} nodes {first} .. {last}, {} mode, motion {:?}, seed {}, body {:.2} m, heading {:.0} deg",
        emu.nodes.len(),
        match cfg.mode {
            Mode::Query => "query".to_owned(),
            Mode::AutoSend { hz, .. } => format!("auto-send {hz} Hz"),
        },
        cfg.motion,
        emu.truth.seed,
        emu.truth.body_height_m,
        emu.truth.heading_deg
    );
    eprintln!("query a node with one byte, e.g.: flextrack-sim query {first}   (Ctrl-C stops)");
    let mut last_counts: Vec<u64> = vec![0; emu.nodes.len()];
    let mut last_time = Instant::now();
    let mut next_status = status.map(|every| Instant::now() + every);
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(50));
        let (Some(every), Some(due)) = (status, next_status) else {
            continue;
        };
        if Instant::now() < due {
            continue;
        }
        next_status = Some(due + every);
        let dt = last_time.elapsed().as_secs_f64();
        last_time = Instant::now();
        let rates: Vec<f64> = emu
            .nodes
            .iter()
            .zip(last_counts.iter_mut())
            .map(|(n, last)| {
                let c = n.counters.replies.load(Ordering::Relaxed);
                let r = (c - *last) as f64 / dt;
                *last = c;
                r
            })
            .collect();
        let total: f64 = rates.iter().sum();
        let min = rates.iter().copied().fold(f64::INFINITY, f64::min);
        let max = rates.iter().copied().fold(0.0, f64::max);
        let (_, activity) = emu.performer.activity_at(emu.now());
        eprintln!(
            "t={:6.1}s  {activity:<12} replies {total:7.0}/s (per node {min:.0}..{max:.0})",
            emu.now()
        );
    }
    emu.stop();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn motions_parse_from_the_command_line() {
        let m = |s: &str| s.parse::<Motion>();
        assert_eq!(m("walk"), Ok(Motion::Walk));
        assert_eq!(m("bow"), Ok(Motion::Hold(Gesture::Bow)));
        assert_eq!(m("take.BVH"), Ok(Motion::Bvh(PathBuf::from("take.BVH"))));
        assert_eq!(
            m("walk-path"),
            Ok(Motion::Script(vec![Move::WalkPath { metres: 100.0 }]))
        );
        assert_eq!(
            m("walk-path:30, crouch, turn:-90,jump:0.4,sit:2,stand"),
            Ok(Motion::Script(vec![
                Move::WalkPath { metres: 30.0 },
                Move::Crouch { depth_m: None },
                Move::Turn { degrees: -90.0 },
                Move::Jump { distance_m: 0.4 },
                Move::Sit { seconds: Some(2.0) },
                Move::Stand { seconds: 3.0 },
            ]))
        );
        assert_eq!(
            m("crouch:0.5"),
            Ok(Motion::Script(vec![Move::Crouch { depth_m: Some(0.5) }]))
        );
        assert_eq!(m("session"), Ok(Motion::Session { minutes: 10.0 }));
        assert_eq!(m("session:2.5"), Ok(Motion::Session { minutes: 2.5 }));
        for bad in [
            "walk-path:-3",
            "jump:7",
            "crouch,wave",
            "session:0",
            "sessions",
            "dance",
            "turn:x",
        ] {
            let e = m(bad).unwrap_err();
            assert!(
                e.contains(bad.split([',', ':']).next().unwrap_or(bad)),
                "{bad}: {e}"
            );
        }
    }

    fn performer() -> Performer {
        Performer::new(
            BodyModel::from_height(1.75),
            0.0,
            Execution::default(),
            ChaCha8Rng::seed_from_u64(9),
        )
    }

    #[test]
    fn grounded_motions_start_at_once_and_loop() {
        let p = performer();
        let plan = Plan::new(&"crouch:0.5,jump".parse().unwrap(), &p.body).unwrap();
        script_motion(&p, &plan);
        assert!(p.sample(0.0).grounded, "grounded from the first instant");
        assert_eq!(p.activity_at(0.5).1, "crouch");
        assert!(p.end().is_none(), "a motion script loops");
        // Over two passes the pelvis goes down by the crouch twice.
        let low = (0..4000)
            .map(|i| p.sample(i as f64 * 0.005).pelvis_position.z)
            .fold(f64::INFINITY, f64::min);
        assert!((p.sample(0.0).pelvis_position.z - low - 0.5).abs() < 1e-3);
    }

    #[test]
    fn after_the_calibration_comes_the_motion() {
        // What follow mode does at the tool's final prompt: the motion blends in then.
        let p = performer();
        p.push(2.0, p.hold(Gesture::TPose), 0.9, 0.0);
        let plan = Plan::new(
            &Motion::Script(vec![Move::Jump { distance_m: 0.0 }]),
            &p.body,
        )
        .unwrap();
        schedule_after(&p, &plan, 10.0);
        assert_eq!(p.activity_at(9.0).1, Gesture::TPose.name());
        assert_eq!(p.activity_at(10.5).1, "jump");
        assert!(!p.sample(10.5).grounded, "blending out of the T-pose");
        assert!(p.sample(11.5).grounded);
        let q = performer();
        schedule_after(&q, &Plan::new(&Motion::Calibrate, &q.body).unwrap(), 5.0);
        assert_eq!(q.activity_at(5.5).1, Gesture::TPose.name());
        // A BVH that cannot be read is an error when the plan is made, not later.
        let missing = Plan::new(&Motion::Bvh(PathBuf::from("/nonexistent/x.bvh")), &q.body);
        assert!(missing.is_err());
    }
}

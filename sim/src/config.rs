//! What the emulator is asked to do: the motion (`--motion`), how nodes are strapped, the
//! whole [`SimConfig`].

use super::*;
use flextrack_shared::body::Segment;
use flextrack_shared::pose::Gesture;
use flextrack_shared::wire::{Baud, FrameType, OutputRate};
use node::Mode;
use performer::{Activity, Execution, Performer};
use std::net::Ipv4Addr;
use std::path::PathBuf;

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
    /// The last this many nodes run protocol-1 firmware: no ring (a ring query gets the
    /// latest cycle, as any query).
    pub legacy_nodes: usize,
    /// With [`Emulator::follow_prompts`]: what the performer does once the calibration is done
    /// (the tool's final prompt, or its prompts stopped): walk by default, or play a clip, a
    /// script...
    pub after_calibration: Motion,
    /// `Some(server)`: every node is a SlimeVR tracker (`--protocol slimevr`) that looks for
    /// the SlimeVR server at this (loopback) address instead of answering JY901 queries.
    pub slimevr_server: Option<std::net::SocketAddr>,
    /// With `slimevr_server`: only the last this many nodes are SlimeVR trackers, the others
    /// JY901 nodes (a mixed set); `None`: all.
    pub slimevr_nodes: Option<usize>,
    /// `--recording`: the nodes play a real recording, one per sensor (its tracks decide the
    /// number of nodes and the segments worn).
    pub recording: Option<std::sync::Arc<crate::recording::Playback>>,
    /// Several performers (`--actors N`): each actor wears `nodes` nodes on `segments`, with
    /// a seed, body and heading of its own; nodes are numbered on across actors.
    pub actors: usize,
    /// A mixed set of several actors: actor K wears one node on each of `actor_segments[K]`
    /// (`nodes` and `segments` then do not apply to them); empty: every actor wears `nodes`
    /// nodes on `segments`.
    pub actor_segments: Vec<Vec<Segment>>,
}

impl SimConfig {
    /// Whether node `number` (1-based) is a SlimeVR tracker.
    pub fn is_slimevr(&self, number: usize) -> bool {
        self.slimevr_server.is_some()
            && number + self.slimevr_nodes.unwrap_or(self.nodes) > self.nodes
    }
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
            baud: Baud::B460800,
            uart_out: None,
            uart_garbage: 0.0,
            legacy_nodes: 0,
            after_calibration: Motion::Walk,
            slimevr_server: None,
            slimevr_nodes: None,
            recording: None,
            actors: 1,
            actor_segments: Vec::new(),
        }
    }
}

//! The hidden session drawn from the seed ([`Truth`]: body, heading, which node sits on which
//! segment and how it is strapped), node addresses, the loopback rule.

use super::*;
use flextrack_shared::body::{BodyModel, Segment};
use flextrack_shared::math::Rotation;
use node::{NodeSpec, Presence, SensorModel};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::net::{Ipv4Addr, SocketAddrV4};
use std::path::Path;

/// The hidden ground truth of a session. Only tests and benchmarks read it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    pub seed: u64,
    /// Actor 0's body and heading (the only actor unless `--actors`).
    pub body_height_m: f64,
    pub heading_deg: f64,
    pub nodes: Vec<TruthNode>,
    /// Every actor with `--actors N` (N > 1): its own seed, body and heading; empty (and not
    /// written) for one actor, whose truth file stays as it was.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub actors: Vec<TruthActor>,
}

/// One actor of a session with several (`--actors`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthActor {
    pub actor: usize,
    pub seed: u64,
    pub body_height_m: f64,
    pub heading_deg: f64,
}

/// Actor `a`'s seed in a session of seed `seed`: actor 0's is the session's own.
pub fn actor_seed(seed: u64, a: usize) -> u64 {
    seed.wrapping_add((a as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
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
    /// The actor who wears it (`--actors`; 0 otherwise).
    #[serde(default)]
    pub actor: usize,
    /// With `--recording`: the label of the recorded sensor this node plays (its segment is
    /// the one the label names); the strapping is then unknown (identity) and the session's
    /// body and heading are not the recording's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sensor_label: Option<String>,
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
        use flextrack_shared::calibration::{Actor, Calibration, NodeBinding};
        let bindings = self
            .nodes
            .iter()
            .filter_map(|n| {
                Some(NodeBinding {
                    node: flextrack_shared::payload::NodeAddr::parse(&n.address)?,
                    actor: n.actor as u8,
                    segment: n.segment,
                    segment_from_sensor: flextrack_shared::math::quat_from_wxyz(n.strapping_wxyz),
                })
            })
            .collect();
        let actors = if self.actors.is_empty() {
            vec![Actor {
                body_height_m: self.body_height_m,
                heading_deg: self.heading_deg,
            }]
        } else {
            self.actors
                .iter()
                .map(|a| Actor {
                    body_height_m: a.body_height_m,
                    heading_deg: a.heading_deg,
                })
                .collect()
        };
        Calibration::of_actors(1, actors, "truth", bindings)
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
    draw_session_numbered(cfg, seed, 1)
}

/// [`draw_session`] with the nodes numbered from `first` (an actor after others).
pub fn draw_session_numbered(
    cfg: &SimConfig,
    seed: u64,
    first: usize,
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
        let number = first + i;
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

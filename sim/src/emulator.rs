//! [`Emulator`]: the nodes' sockets and threads, the performer's plan, start and stop.

use super::*;
use clip::Clip;
use flextrack_bvh::Bvh;
use flextrack_shared::body::BodyModel;
use flextrack_shared::math::quat_to_wxyz;
use flextrack_shared::pose::Gesture;
use node::{Mode, Node, NodeSpec};
use performer::{Activity, Performer, script_calibration};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::net::{SocketAddrV4, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// A running emulator.
pub struct Emulator {
    pub truth: Truth,
    /// The shared medium, when the channel model is on.
    pub medium: Option<Arc<channel::Medium>>,
    /// Actor 0's performer (the only one unless `--actors`).
    pub performer: Arc<Performer>,
    /// Every actor's performer, by actor.
    pub performers: Vec<Arc<Performer>>,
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
        if let Some(k) = cfg.slimevr_nodes
            && k > cfg.nodes
        {
            return Err(SimError::Config(format!(
                "--slimevr-nodes {k}: more than the {} nodes",
                cfg.nodes
            )));
        }
        if let Some(s) = cfg.slimevr_server {
            require_loopback(s)?;
            if cfg.uart_out.is_some() {
                return Err(SimError::Config(
                    "--protocol slimevr and --uart-out: a SlimeVR tracker has no JY901 UART here"
                        .into(),
                ));
            }
        }
        let seed = cfg.seed.unwrap_or_else(rand::random);
        // A recording decides the nodes: one per sensor, on the segments its labels name.
        let played;
        let cfg = match &cfg.recording {
            Some(p) => {
                if cfg.slimevr_server.is_some() {
                    return Err(SimError::Config(
                        "--recording plays JY901 nodes (--protocol slimevr is not supported with it)".into(),
                    ));
                }
                played = SimConfig {
                    nodes: p.tracks().len(),
                    segments: p.segments(),
                    ..cfg.clone()
                };
                &played
            }
            None => cfg,
        };
        let actors = cfg.actors.max(1);
        if actors > 1 && cfg.recording.is_some() {
            return Err(SimError::Config(
                "--actors and --recording: a recording is one capture (its own actors, if any)"
                    .into(),
            ));
        }
        if !cfg.actor_segments.is_empty() && cfg.actor_segments.len() != actors {
            return Err(SimError::Config(format!(
                "{} segment lists for {actors} actors (give one, or one per actor)",
                cfg.actor_segments.len()
            )));
        }
        // What each actor wears.
        let wear: Vec<SimConfig> = (0..actors)
            .map(|a| match cfg.actor_segments.get(a) {
                Some(segs) => SimConfig {
                    nodes: segs.len(),
                    segments: segs.clone(),
                    ..cfg.clone()
                },
                None => cfg.clone(),
            })
            .collect();
        let total: usize = wear.iter().map(|w| w.nodes).sum();
        if total > flextrack_shared::payload::MAX_NODES {
            return Err(SimError::Config(format!(
                "--actors {actors}: {total} nodes, more than a service's table holds ({})",
                flextrack_shared::payload::MAX_NODES
            )));
        }
        // Every actor: a session of its own (seed, body, heading, nodes), nodes numbered on
        // across actors. Actor 0's seed is the session's, so one actor is as before.
        let mut drawn = Vec::with_capacity(actors);
        let mut first = 1;
        for (a, w) in wear.iter().enumerate() {
            let seed_a = actor_seed(seed, a);
            let (body, heading, specs) = draw_session_numbered(w, seed_a, first)?;
            first += w.nodes;
            drawn.push((seed_a, body, heading, specs));
        }
        if cfg.recording.is_some() {
            // Nothing of a real node's strapping or drift is known but its segment.
            for s in &mut drawn[0].3 {
                s.model.segment_from_sensor = flextrack_shared::math::Rotation::identity();
                s.model.drift_rad_per_s = 0.0;
                s.model.disturbance = None;
            }
        }
        // Which node is a SlimeVR tracker counts over every actor's nodes.
        let all = SimConfig {
            nodes: total,
            ..cfg.clone()
        };
        let (body, heading) = (drawn[0].1.clone(), drawn[0].2);
        let truth = Truth {
            seed,
            body_height_m: body.height_m,
            heading_deg: heading.to_degrees(),
            nodes: drawn
                .iter()
                .enumerate()
                .flat_map(|(a, d)| d.3.iter().map(move |s| (a, s)))
                .map(|(actor, s)| TruthNode {
                    number: s.number,
                    address: if all.is_slimevr(s.number) {
                        flextrack_shared::payload::NodeAddr::slimevr(
                            crate::slimevr::mac_of(s.number),
                            0,
                        )
                        .to_string()
                    } else {
                        s.addr.to_string()
                    },
                    segment: s.model.segment,
                    strapping_wxyz: quat_to_wxyz(&s.model.segment_from_sensor),
                    drift_deg_per_min: s.model.drift_rad_per_s.to_degrees() * 60.0,
                    disturbance: s.model.disturbance,
                    actor,
                    sensor_label: cfg.recording.as_ref().and_then(|p| {
                        p.tracks()
                            .iter()
                            .find(|t| t.segment == Some(s.model.segment))
                            .map(|t| t.label.clone())
                    }),
                })
                .collect(),
            // One actor: the truth file as it always was (its fields above say it all).
            actors: if actors > 1 {
                drawn
                    .iter()
                    .enumerate()
                    .map(|(actor, d)| TruthActor {
                        actor,
                        seed: d.0,
                        body_height_m: d.1.height_m,
                        heading_deg: d.2.to_degrees(),
                    })
                    .collect()
            } else {
                Vec::new()
            },
        };
        let mut performers = Vec::with_capacity(actors);
        for (seed_a, body_a, heading_a, _) in &drawn {
            let p = Arc::new(Performer::new(
                body_a.clone(),
                *heading_a,
                cfg.execution,
                ChaCha8Rng::seed_from_u64(seed_a ^ 0x005E_ED0F_BEEF),
            ));
            let plan = Plan::new(&cfg.motion, body_a)?;
            script_motion(&p, &plan);
            performers.push(p);
        }
        let performer = performers[0].clone();
        let specs: Vec<(usize, NodeSpec)> = drawn
            .into_iter()
            .enumerate()
            .flat_map(|(a, d)| d.3.into_iter().map(move |s| (a, s)))
            .collect();
        let cfg = &all;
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
        for (actor, spec) in specs {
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
                performers[actor].clone(),
                epoch,
                &cfg.frames,
                cfg.sensor_rate,
                cfg.baud,
                rng,
            );
            node.channel = medium.clone();
            if let Some(p) = &cfg.recording {
                let track = p
                    .tracks()
                    .iter()
                    .position(|t| t.segment == Some(node.spec.model.segment))
                    .ok_or_else(|| SimError::Config("internal: a track per node".into()))?;
                node.recording = Some((p.clone(), track));
            }
            node.ring = node.spec.number + cfg.legacy_nodes <= cfg.nodes;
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
            let slimevr = cfg
                .slimevr_server
                .filter(|_| cfg.is_slimevr(node.spec.number));
            let job: Box<dyn FnOnce() + Send> = match socket {
                Some(socket) => match slimevr {
                    Some(server) => Box::new(move || node.serve_slimevr(&socket, server, &stop)),
                    None => Box::new(move || node.serve(&socket, mode, &stop)),
                },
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
            performers,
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
        // Every actor follows the prompts (each with its own reactions, from its own seed).
        for (a, performer) in self.performers.clone().into_iter().enumerate() {
            let plan = Plan::new(&self.after_calibration, &performer.body)?;
            let finale = move |p: &Performer, at: f64| schedule_after(p, &plan, at);
            let (topics, epoch, stop, seed) = (
                topics.clone(),
                self.epoch,
                self.stop.clone(),
                actor_seed(self.truth.seed, a),
            );
            // Open the subscription before returning, so that no prompt is missed.
            let (tx, rx) = std::sync::mpsc::channel();
            let t = std::thread::Builder::new()
                .name(format!("follow-prompts-{a}"))
                .spawn(move || {
                    let r = follow::follow(
                        &topics,
                        performer,
                        epoch,
                        reactions,
                        a as u8,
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
        }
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
pub(crate) enum Plan {
    Motion(Motion),
    Clip(Arc<Clip>),
}

impl Plan {
    pub(crate) fn new(motion: &Motion, body: &BodyModel) -> Result<Plan, SimError> {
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
pub(crate) fn script_motion(p: &Performer, plan: &Plan) {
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
pub(crate) fn schedule_after(p: &Performer, plan: &Plan, at: f64) {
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

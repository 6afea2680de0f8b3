//! `flextrack-service`: the PC station of the paper (section 2.2) as a long-running service.
//!
//! Threads, each with one job:
//! - **query loop** ([`query`]): queries nodes, decodes replies, publishes node samples and
//!   skeleton frames. Never allocates, locks or blocks on anything but its own socket.
//! - **detection** ([`detect`]): 1 Hz probes, adds answering nodes, removes stale ones,
//!   publishes table events.
//! - **statistics** ([`stats`]): 1 Hz rates, loss, round-trip times, loop jitter.
//! - **control** ([`control`]): the calibration request-response server.
//! - **node control** ([`nodes`]): configures, zeroes and identifies nodes on request.
//!
//! They share the lock-free inquiry table ([`table`]) and one UDP socket.

mod calibration;
mod control;
mod detect;
mod nodes;
mod query;
pub mod replay;
mod rings;
mod skeletons;
pub mod slimevr;
mod stats;
mod table;

pub use detect::Subnet;
pub use query::Strategy;

use calibration::LoopCalibration;
use detect::DetectConfig;
use flextrack_ipc::{Ipc, IpcError};
use flextrack_shared::calibration::{Calibration, CalibrationError};
use flextrack_shared::payload::Topics;
use flextrack_shared::rawlog::RawLogError;
use query::{LoopConfig, QueryLoop};
use socket2::{Domain, Protocol, Socket, Type};
use std::net::{SocketAddr, SocketAddrV4, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::thread::JoinHandle;
use std::time::Duration;
use table::Table;

/// Why the service stopped or could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error("{what}: {source}")]
    Io {
        what: String,
        source: std::io::Error,
    },
    #[error("calibration {}: {source}", path.display())]
    Calibration {
        path: PathBuf,
        source: CalibrationError,
    },
    #[error("raw log {}: {source}", path.display())]
    RawLog { path: PathBuf, source: RawLogError },
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("{0}")]
    Invalid(String),
    /// A file named on the command line that could not be read (`what`: calibration, raw log).
    #[error("{what} {source}")]
    Input {
        what: &'static str,
        source: flextrack_app::InputError,
    },
    #[error("{thread} thread: {source}")]
    Thread {
        thread: &'static str,
        source: Box<ServiceError>,
    },
    #[error("{0} thread panicked")]
    Panicked(&'static str),
    #[error(
        "another flextrack-service (pid {pid}) already publishes on topics {prefix:?}; stop it, or give this one another --topics PREFIX"
    )]
    AlreadyRunning { prefix: String, pid: String },
}

/// Held while a service (or a replay) publishes on a prefix: an exclusive `flock` on
/// `$TMPDIR/flextrack-service-<prefix>.lock`, which holds the owner's pid. The kernel releases
/// it when the process dies, so a killed service never blocks a restart.
pub struct PrefixLock {
    _file: std::fs::File,
}

/// Takes the prefix's lock, or says which process holds it.
pub fn lock_prefix(topics: &Topics) -> Result<PrefixLock, ServiceError> {
    use std::io::{Read as _, Seek as _, Write as _};
    let safe: String = topics
        .prefix()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let path = std::env::temp_dir().join(format!("flextrack-service-{safe}.lock"));
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| ServiceError::io(format!("opening the lock file {}", path.display()), e))?;
    if rustix::fs::flock(&file, rustix::fs::FlockOperation::NonBlockingLockExclusive).is_err() {
        let mut pid = String::new();
        let _ = file.read_to_string(&mut pid);
        let pid = pid.trim();
        return Err(ServiceError::AlreadyRunning {
            prefix: topics.prefix().to_owned(),
            pid: if pid.is_empty() {
                "unknown".into()
            } else {
                pid.to_owned()
            },
        });
    }
    let _ = file.set_len(0);
    let _ = file.rewind();
    let _ = write!(file, "{}", std::process::id());
    let _ = file.flush();
    Ok(PrefixLock { _file: file })
}

impl ServiceError {
    fn io(what: impl Into<String>, source: std::io::Error) -> ServiceError {
        ServiceError::Io {
            what: what.into(),
            source,
        }
    }
}
/// Everything `flextrack-service` is told.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    pub topics: Topics,
    /// Local address of the one UDP socket (auto-sending nodes send here).
    pub bind: SocketAddrV4,
    pub scan: Vec<Subnet>,
    pub port: u16,
    pub static_nodes: Vec<SocketAddrV4>,
    pub stale_after: Duration,
    pub strategy: Strategy,
    pub interval: Duration,
    pub reply_timeout: Duration,
    pub min_query_gap: Duration,
    pub calibration: Option<PathBuf>,
    /// Log a statistics summary every this many seconds (0: never).
    pub log_every_s: u32,
    /// Pull drifting node headings back while the subject rests or moves slowly
    /// (`shared::drift`); `--no-drift-correction` to compare.
    pub drift_correction: bool,
    /// Smooth the segments' orientations (`shared::smooth`, a One Euro filter);
    /// `--no-smoothing` to compare.
    pub smoothing: bool,
    /// Ask for real-time scheduling of the query loop (`SCHED_FIFO`; `--no-realtime` not).
    pub realtime: bool,
    /// How far behind the present a skeleton frame shows the body: each segment at that
    /// instant of sensor time, interpolated between its node's cycles around it (0: every
    /// segment at its newest sample, with its age). At most [`MAX_SKELETON_DELAY`].
    pub skeleton_delay: Duration,
    /// SlimeVR trackers as nodes (`--slimevr-accept`): `None`, none.
    pub slimevr: Option<slimevr::SlimeConfig>,
}

/// The longest `--skeleton-delay`: what a node's history holds at 200 Hz less a cycle.
pub const MAX_SKELETON_DELAY: Duration = Duration::from_millis(30);

/// The default `--skeleton-delay`: the 17-node p99 latency of a cycle on the Wi-Fi model
/// (9 ms; README), so that nearly every segment of a frame is between two real cycles.
pub const DEFAULT_SKELETON_DELAY: Duration = Duration::from_millis(10);

impl Default for ServiceConfig {
    fn default() -> ServiceConfig {
        ServiceConfig {
            topics: Topics::default(),
            bind: SocketAddrV4::new([127, 0, 0, 1].into(), 0),
            scan: vec![Subnet {
                base: [127, 0, 1, 0].into(),
                prefix: 24,
            }],
            port: 9250,
            static_nodes: Vec::new(),
            stale_after: Duration::from_secs(1),
            strategy: Strategy::Ring,
            interval: Duration::from_millis(1),
            reply_timeout: Duration::from_millis(2),
            min_query_gap: Duration::from_millis(1),
            calibration: None,
            log_every_s: 10,
            drift_correction: true,
            smoothing: true,
            realtime: true,
            skeleton_delay: DEFAULT_SKELETON_DELAY,
            slimevr: None,
        }
    }
}

/// The service's UDP socket: non-blocking sends, large buffers so that bursts of replies wait
/// in the kernel rather than being dropped.
pub fn open_socket(bind: SocketAddrV4) -> Result<UdpSocket, ServiceError> {
    let s = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP))
        .map_err(|e| ServiceError::io("creating the UDP socket", e))?;
    let _ = s.set_recv_buffer_size(4 << 20);
    let _ = s.set_send_buffer_size(1 << 20);
    s.bind(&SocketAddr::V4(bind).into())
        .map_err(|e| ServiceError::io(format!("binding the service socket to {bind}"), e))?;
    s.set_nonblocking(true)
        .map_err(|e| ServiceError::io("making the socket non-blocking", e))?;
    Ok(s.into())
}

/// Loads and checks a calibration file.
pub fn load_calibration(path: &Path) -> Result<Calibration, ServiceError> {
    let text = flextrack_app::read_input_to_string(path, flextrack_app::limits::CALIBRATION)
        .map_err(|source| ServiceError::Input {
            what: "calibration",
            source,
        })?;
    Calibration::from_json(&text).map_err(|source| ServiceError::Calibration {
        path: path.to_owned(),
        source,
    })
}

/// A named thread of the service and what its job returns.
type Job = (&'static str, JoinHandle<Result<(), ServiceError>>);

/// A thread of the service: when its job fails, `stop` is set so that the others end too.
fn spawn(
    name: &'static str,
    stop: &Arc<AtomicBool>,
    job: impl FnOnce() -> Result<(), ServiceError> + Send + 'static,
) -> Result<Job, ServiceError> {
    let stop = stop.clone();
    std::thread::Builder::new()
        .name(name.replace(' ', "-"))
        .spawn(move || {
            let r = job();
            if r.is_err() {
                stop.store(true, Ordering::Relaxed);
            }
            r
        })
        .map(|h| (name, h))
        .map_err(|e| ServiceError::io(format!("starting the {name} thread"), e))
}

/// Runs the service until `stop` is set. Every thread stops and drops its iceoryx2 ports, so
/// nothing is left in shared memory.
pub fn run(cfg: &ServiceConfig, stop: Arc<AtomicBool>) -> Result<(), ServiceError> {
    if cfg.skeleton_delay > MAX_SKELETON_DELAY {
        return Err(ServiceError::Invalid(format!(
            "--skeleton-delay {:?}: at most {:?} (a node's history holds 40 ms at 200 Hz)",
            cfg.skeleton_delay, MAX_SKELETON_DELAY
        )));
    }
    let _lock = lock_prefix(&cfg.topics)?;
    let socket = Arc::new(open_socket(cfg.bind)?);
    let local = socket
        .local_addr()
        .map_err(|e| ServiceError::io("reading the socket address", e))?;
    let table = Arc::new(Table::new());
    let last_id = Arc::new(AtomicU64::new(0));
    let segments = stats::no_segments();
    let in_force = control::InForce::default();
    let (to_loop, from_control) = mpsc::sync_channel::<Box<LoopCalibration>>(1);
    let (retire, retired) = mpsc::sync_channel::<Box<LoopCalibration>>(4);

    let mut initial = None;
    let mut initial_loop = None;
    if let Some(path) = &cfg.calibration {
        let cal = load_calibration(path)?;
        let lc = LoopCalibration::new(&cal, &last_id);
        tracing::info!(
            "calibration {} from {}: {} bindings",
            lc.id,
            path.display(),
            lc.bindings.len()
        );
        initial = Some(cal.with_created_unix_ms(lc.id));
        initial_loop = Some(Arc::new(lc.clone()));
        to_loop.try_send(Box::new(lc)).map_err(|_| {
            ServiceError::Invalid("internal: calibration channel full at start-up".into())
        })?;
    }

    // Fail early and clearly if shared memory cannot be opened.
    drop(Ipc::new(&cfg.topics, "flextrack-service")?);

    tracing::info!(
        "flextrack-service on {local}: strategy {}, interval {:?}, topics {}",
        cfg.strategy.name(),
        cfg.interval,
        cfg.topics.prefix()
    );

    let mut threads = Vec::new();
    {
        let (socket, table, stop2, topics) = (
            socket.clone(),
            table.clone(),
            stop.clone(),
            cfg.topics.clone(),
        );
        let lcfg = LoopConfig {
            strategy: cfg.strategy,
            interval: cfg.interval,
            reply_timeout: cfg.reply_timeout,
            min_query_gap: cfg.min_query_gap,
            drift_correction: cfg.drift_correction,
            smoothing: cfg.smoothing,
            ring: cfg.strategy == Strategy::Ring,
            skeleton_delay: cfg.skeleton_delay,
        };
        let rt = cfg.realtime;
        threads.push(spawn("query loop", &stop, move || {
            if rt {
                use flextrack_app::realtime;
                match realtime::request(realtime::QUERY_LOOP_PRIORITY) {
                    realtime::Outcome::Granted => tracing::info!(
                        "query loop: real-time scheduling (SCHED_FIFO, priority {})",
                        realtime::QUERY_LOOP_PRIORITY
                    ),
                    realtime::Outcome::Refused(e) => tracing::warn!(
                        "query loop: real-time scheduling refused ({e}): it runs at normal priority and a busy machine can stall it (grant CAP_SYS_NICE or an rtprio limit, or pass --no-realtime to silence this)"
                    ),
                }
            }
            let ipc = Ipc::new(&topics, "flextrack-service-loop")?;
            let outputs = query::Outputs {
                samples: ipc.node_samples_publisher()?,
                skeletons: skeletons::Skeletons::new(
                    &ipc,
                    flextrack_estimate::EstimatorConfig {
                        smoothing: lcfg.smoothing,
                        drift_correction: lcfg.drift_correction,
                    },
                )?,
                calibrations: from_control,
                retired: retire,
            };
            QueryLoop::new(&socket, &table, lcfg, outputs).run(&stop2);
            Ok(())
        })?);
    }
    {
        let (socket, table, stop2, topics, in_force) = (
            socket.clone(),
            table.clone(),
            stop.clone(),
            cfg.topics.clone(),
            in_force.clone(),
        );
        let dcfg = DetectConfig {
            scan: cfg.scan.clone(),
            port: cfg.port,
            static_nodes: cfg.static_nodes.clone(),
            stale_after: cfg.stale_after,
            probe_every: Duration::from_secs(1),
            probe_via_loop: matches!(
                cfg.strategy,
                Strategy::Sequential | Strategy::RoundRobin | Strategy::Adaptive | Strategy::Ring
            ),
            unprompted_ok: cfg.strategy == Strategy::Passive,
        };
        threads.push(spawn("detection", &stop, move || {
            let ipc = Ipc::new(&topics, "flextrack-service-detect")?;
            let events = detect::TableEvents {
                out: ipc.table_events_publisher()?,
                in_force,
            };
            detect::run(&dcfg, &socket, &table, events, &stop2)?;
            Ok(())
        })?);
    }
    {
        let (table, stop2, topics, segments) = (
            table.clone(),
            stop.clone(),
            cfg.topics.clone(),
            segments.clone(),
        );
        let scfg = stats::StatsConfig {
            period: Duration::from_secs(1),
            strategy: cfg.strategy.id(),
            interval: cfg.interval,
            log_every: cfg.log_every_s,
        };
        threads.push(spawn("statistics", &stop, move || {
            let ipc = Ipc::new(&topics, "flextrack-service-stats")?;
            let out = ipc.statistics_publisher()?;
            stats::run(&scfg, &table, &segments, out, &stop2)?;
            Ok(())
        })?);
    }
    {
        let (socket, table, stop2, topics) = (
            socket.clone(),
            table.clone(),
            stop.clone(),
            cfg.topics.clone(),
        );
        threads.push(spawn("node control", &stop, move || {
            let ipc = Ipc::new(&topics, "flextrack-service-nodes")?;
            nodes::run(&ipc, &socket, &table, &stop2)?;
            Ok(())
        })?);
    }
    {
        let (table, stop2, topics, segments, last_id, in_force) = (
            table.clone(),
            stop.clone(),
            cfg.topics.clone(),
            segments.clone(),
            last_id.clone(),
            in_force.clone(),
        );
        threads.push(spawn("control", &stop, move || {
            let ipc = Ipc::new(&topics, "flextrack-service-control")?;
            control::Control {
                ipc: &ipc,
                table: &table,
                to_loop,
                retired,
                last_id: &last_id,
                segments: &segments,
                in_force,
                initial,
            }
            .run(initial_loop, &stop2)?;
            Ok(())
        })?);
    }
    if let Some(sc) = &cfg.slimevr {
        let socket = slimevr::open(sc)?;
        tracing::info!(
            "slimevr: listening on {} ({})",
            sc.bind,
            match &sc.accept {
                slimevr::Accept::All => "every tracker accepted".to_owned(),
                slimevr::Accept::Only(m) => format!("{} accepted MACs", m.len()),
            }
        );
        let (table, stop2, topics, accept, stale, in_force) = (
            table.clone(),
            stop.clone(),
            cfg.topics.clone(),
            sc.accept.clone(),
            cfg.stale_after,
            in_force.clone(),
        );
        threads.push(spawn("slimevr", &stop, move || {
            let ipc = Ipc::new(&topics, "flextrack-service-slimevr")?;
            let events = detect::TableEvents {
                out: ipc.table_events_publisher()?,
                in_force,
            };
            slimevr::run(&socket, &table, &events, accept, stale, &stop2)
        })?);
    }

    let mut first_error = None;
    for (name, t) in threads {
        let failed = match t.join() {
            Ok(Ok(())) => None,
            Ok(Err(e)) => Some(ServiceError::Thread {
                thread: name,
                source: Box::new(e),
            }),
            Err(_) => Some(ServiceError::Panicked(name)),
        };
        if let Some(e) = failed {
            // One thread failing stops the others.
            stop.store(true, Ordering::Relaxed);
            tracing::error!("{e}");
            first_error.get_or_insert(e);
        }
    }
    match first_error {
        Some(e) => Err(e),
        None => {
            tracing::info!("flextrack-service stopped");
            Ok(())
        }
    }
}

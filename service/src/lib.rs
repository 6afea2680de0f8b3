//! `flextrack-service`: the PC station of the paper (section 2.2) as a long-running service.
//!
//! Threads, each with one job:
//! - **query loop** ([`query`]): queries nodes, decodes replies, publishes node samples and
//!   skeleton frames. Never allocates, locks or blocks on anything but its own socket.
//! - **detection** ([`detect`]): 1 Hz probes, adds answering nodes, removes stale ones,
//!   publishes table events.
//! - **statistics** ([`stats`]): 1 Hz rates, loss, round-trip times, loop jitter.
//! - **control** ([`control`]): the calibration request-response server.
//!
//! They share the lock-free inquiry table ([`table`]) and one UDP socket.

pub mod control;
pub mod detect;
pub mod query;
pub mod replay;
pub mod skeleton;
pub mod stats;
pub mod table;

use anyhow::Context;
use detect::{DetectConfig, Subnet};
use flextrack_ipc::Ipc;
use flextrack_shared::calibration::Calibration;
use flextrack_shared::frame::Topics;
use query::{LoopCalibration, LoopConfig, QueryLoop, Strategy};
use socket2::{Domain, Protocol, Socket, Type};
use std::net::{SocketAddr, SocketAddrV4, UdpSocket};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::time::Duration;
use table::Table;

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
}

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
            strategy: Strategy::Adaptive,
            interval: Duration::from_millis(1),
            reply_timeout: Duration::from_millis(2),
            min_query_gap: Duration::from_millis(1),
            calibration: None,
            log_every_s: 10,
        }
    }
}

/// The service's UDP socket: non-blocking sends, large buffers so that bursts of replies wait
/// in the kernel rather than being dropped.
pub fn open_socket(bind: SocketAddrV4) -> anyhow::Result<UdpSocket> {
    let s = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP))
        .context("creating the UDP socket")?;
    let _ = s.set_recv_buffer_size(4 << 20);
    let _ = s.set_send_buffer_size(1 << 20);
    s.bind(&SocketAddr::V4(bind).into())
        .with_context(|| format!("binding the service socket to {bind}"))?;
    s.set_nonblocking(true)
        .context("making the socket non-blocking")?;
    Ok(s.into())
}

/// Loads and checks a calibration file.
pub fn load_calibration(path: &std::path::Path) -> anyhow::Result<Calibration> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading calibration {}", path.display()))?;
    Calibration::from_json(&text).with_context(|| format!("calibration {}", path.display()))
}

/// Runs the service until `stop` is set. Every thread stops and drops its iceoryx2 ports, so
/// nothing is left in shared memory.
pub fn run(cfg: &ServiceConfig, stop: Arc<AtomicBool>) -> anyhow::Result<()> {
    let socket = Arc::new(open_socket(cfg.bind)?);
    let local = socket.local_addr().context("reading the socket address")?;
    let table = Arc::new(Table::new());
    let last_id = Arc::new(AtomicU64::new(0));
    let segments = stats::no_segments();
    let (to_loop, from_control) = mpsc::sync_channel::<Box<LoopCalibration>>(1);
    let (retire, retired) = mpsc::sync_channel::<Box<LoopCalibration>>(4);

    let mut initial = None;
    let mut initial_request = None;
    if let Some(path) = &cfg.calibration {
        let cal = load_calibration(path)?;
        let lc = control::prepare(&cal, &last_id)?;
        let mut req = cal.to_request()?;
        req.created_unix_ms = lc.id;
        initial_request = Some(req);
        tracing::info!(
            "calibration {} from {}: {} bindings",
            lc.id,
            path.display(),
            lc.bindings.len()
        );
        initial = Some(Arc::new(lc.clone()));
        to_loop
            .try_send(Box::new(lc))
            .map_err(|_| anyhow::anyhow!("internal: calibration channel full at start-up"))?;
    }

    // Fail early and clearly if shared memory cannot be opened.
    let probe = Ipc::new(&cfg.topics, "flextrack-service").context("opening iceoryx2")?;
    drop(probe);

    tracing::info!(
        "flextrack-service on {local}: strategy {}, interval {:?}, topics {}",
        cfg.strategy.name(),
        cfg.interval,
        cfg.topics.prefix()
    );

    let mut threads: Vec<(&str, std::thread::JoinHandle<anyhow::Result<()>>)> = Vec::new();
    // A thread that fails sets `stop`, so that the others end too.
    let spawn = |name: &'static str,
                 stop: Arc<AtomicBool>,
                 f: Box<dyn FnOnce() -> anyhow::Result<()> + Send>| {
        std::thread::Builder::new()
            .name(name.replace(' ', "-"))
            .spawn(move || {
                let r = f();
                if r.is_err() {
                    stop.store(true, Ordering::Relaxed);
                }
                r
            })
            .map(|h| (name, h))
    };
    {
        let (socket, table, stop, topics) = (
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
        };
        threads.push(spawn(
            "query loop",
            stop.clone(),
            Box::new(move || {
                let ipc = Ipc::new(&topics, "flextrack-service-loop")?;
                let samples = ipc.node_samples_publisher()?;
                let skeleton = ipc.skeleton_publisher()?;
                let mut ql = QueryLoop::new(
                    &socket,
                    &table,
                    lcfg,
                    samples,
                    skeleton,
                    from_control,
                    retire,
                );
                ql.run(&stop);
                Ok(())
            }),
        )?);
    }
    {
        let (socket, table, stop, topics) = (
            socket.clone(),
            table.clone(),
            stop.clone(),
            cfg.topics.clone(),
        );
        let dcfg = DetectConfig {
            scan: cfg.scan.clone(),
            port: cfg.port,
            static_nodes: cfg.static_nodes.clone(),
            stale_after: cfg.stale_after,
            probe_every: Duration::from_secs(1),
            probe_via_loop: matches!(
                cfg.strategy,
                Strategy::Sequential | Strategy::RoundRobin | Strategy::Adaptive
            ),
        };
        threads.push(spawn(
            "detection",
            stop.clone(),
            Box::new(move || {
                let ipc = Ipc::new(&topics, "flextrack-service-detect")?;
                let events = ipc.table_events_publisher()?;
                detect::run(&dcfg, &socket, &table, events, &stop)?;
                Ok(())
            }),
        )?);
    }
    {
        let (table, stop, topics, segments) = (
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
        threads.push(spawn(
            "statistics",
            stop.clone(),
            Box::new(move || {
                let ipc = Ipc::new(&topics, "flextrack-service-stats")?;
                let out = ipc.statistics_publisher()?;
                stats::run(&scfg, &table, &segments, out, &stop)?;
                Ok(())
            }),
        )?);
    }
    {
        let (table, stop, topics, segments, last_id) = (
            table.clone(),
            stop.clone(),
            cfg.topics.clone(),
            segments.clone(),
            last_id.clone(),
        );
        threads.push(spawn(
            "control",
            stop.clone(),
            Box::new(move || {
                let ipc = Ipc::new(&topics, "flextrack-service-control")?;
                control::run(
                    &ipc,
                    &table,
                    &to_loop,
                    &retired,
                    &last_id,
                    &segments,
                    initial,
                    initial_request,
                    &stop,
                )?;
                Ok(())
            }),
        )?);
    }

    let mut first_error = None;
    for (name, t) in threads {
        match t.join() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                // One thread failing stops the others.
                stop.store(true, Ordering::Relaxed);
                tracing::error!("{name} thread failed: {e:#}");
                first_error.get_or_insert(e.context(format!("{name} thread")));
            }
            Err(_) => {
                stop.store(true, Ordering::Relaxed);
                first_error.get_or_insert(anyhow::anyhow!("{name} thread panicked"));
            }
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

//! `flextrack-dump`: subscribe to one flextrack topic and print it, one row per sample.
//!
//! This is the template for every client: open [`Ipc`], make a subscriber, wait on its
//! listener, drain, write. Nothing here can slow the service: a client that stops reading
//! only loses its own oldest samples.

use flextrack_ipc::{Ipc, IpcError};
use flextrack_shared::body::Segment;
use flextrack_shared::payload::{SkeletonFrame, Statistics, TableEvent, Topics};
use flextrack_shared::rows;
use serde_json::json;
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Topic {
    /// Node samples, one row per sample.
    Nodes,
    /// Skeleton frames, one row per segment.
    Skeleton,
    /// Service statistics (1 Hz), one row per node.
    Stats,
    /// Inquiry-table changes.
    Events,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Csv,
    Json,
}

pub struct DumpConfig {
    pub topics: Topics,
    pub topic: Topic,
    pub format: Format,
    /// Stop after this many rows' samples (node samples, frames, periods, events).
    pub count: Option<u64>,
    pub duration: Option<Duration>,
    /// `skeleton`: the actor whose frames are printed (0-based).
    pub actor: u8,
}

/// What a run printed.
#[derive(Debug, Default, Clone, Copy)]
pub struct Summary {
    pub samples: u64,
    /// Node samples missing according to the per-node sequence numbers.
    pub sequence_gaps: u64,
}

/// One row per segment of a skeleton frame.
pub fn skeleton_rows(
    f: &SkeletonFrame,
    format: Format,
    out: &mut dyn Write,
) -> std::io::Result<()> {
    for seg in Segment::ALL {
        match format {
            Format::Csv => writeln!(out, "{}", rows::skeleton_csv(f, seg))?,
            Format::Json => writeln!(out, "{}", rows::skeleton_json(f, seg))?,
        }
    }
    Ok(())
}

fn stats_rows(s: &Statistics, format: Format, out: &mut dyn Write) -> std::io::Result<()> {
    for n in s.nodes() {
        let seg = Segment::from_id(n.segment).map_or("", |s| s.name());
        match format {
            Format::Csv => writeln!(
                out,
                "{},{},{},{:.1},{:.1},{:.4},{:.1},{:.1},{:.4},{:.0},{:.0},{},{},{},{},{},{},{},{},{:.0},{:.0},{:.0},{},{}",
                s.time_ns,
                n.addr,
                seg,
                n.rate_hz,
                n.fresh_hz,
                n.repeat_ratio,
                n.sensor_hz,
                n.query_hz,
                n.loss,
                n.rtt_p50_us,
                n.rtt_p99_us,
                n.rejected_frames,
                n.queries,
                n.replies,
                n.protocol,
                n.cycles_lost,
                n.cycles_recovered,
                n.duplicates,
                n.ring_refused,
                s.loop_period_p50_us,
                s.loop_period_p99_us,
                s.loop_period_max_us,
                s.unknown_sender,
                s.malformed
            )?,
            Format::Json => writeln!(
                out,
                "{}",
                json!({"time_ns": s.time_ns, "node": n.addr.to_string(), "segment": seg,
                       "rate_hz": n.rate_hz, "fresh_hz": n.fresh_hz,
                       "repeat_ratio": n.repeat_ratio, "sensor_hz": n.sensor_hz,
                       "query_hz": n.query_hz, "loss": n.loss, "rtt_p50_us": n.rtt_p50_us,
                       "rtt_p99_us": n.rtt_p99_us, "rejected_frames": n.rejected_frames,
                       "queries": n.queries, "replies": n.replies,
                       "protocol": n.protocol, "cycles_lost": n.cycles_lost,
                       "cycles_recovered": n.cycles_recovered, "duplicates": n.duplicates,
                       "ring_refused": n.ring_refused,
                       "loop_period_p50_us": s.loop_period_p50_us,
                       "loop_period_p99_us": s.loop_period_p99_us,
                       "loop_period_max_us": s.loop_period_max_us,
                       "unknown_sender": s.unknown_sender, "malformed": s.malformed})
            )?,
        }
    }
    Ok(())
}

fn event_row(e: &TableEvent, format: Format, out: &mut dyn Write) -> std::io::Result<()> {
    let kind = match e.kind {
        flextrack_shared::payload::table_event::ADDED => "added",
        flextrack_shared::payload::table_event::REMOVED => "removed",
        flextrack_shared::payload::table_event::REFUSED => "refused",
        flextrack_shared::payload::table_event::USER_ACTION => "user-action",
        _ => "unknown",
    };
    match format {
        Format::Csv => writeln!(
            out,
            "{},{},{},{},{},{}",
            e.time_ns,
            kind,
            e.addr,
            e.slot,
            e.table_size,
            if e.actor == u8::MAX {
                String::new()
            } else {
                e.actor.to_string()
            }
        ),
        Format::Json => writeln!(
            out,
            "{}",
            json!({"time_ns": e.time_ns, "event": kind, "node": e.addr.to_string(),
                   "slot": e.slot, "table_size": e.table_size, "detail": e.detail,
                   "actor": (e.actor != u8::MAX).then_some(e.actor)})
        ),
    }
}

/// The CSV header of a topic.
pub fn header(topic: Topic) -> &'static str {
    match topic {
        Topic::Nodes => rows::NODE_CSV_HEADER,
        Topic::Skeleton => rows::SKELETON_CSV_HEADER,
        Topic::Stats => {
            "time_ns,node,segment,rate_hz,fresh_hz,repeat_ratio,sensor_hz,query_hz,loss,rtt_p50_us,rtt_p99_us,rejected_frames,queries,replies,protocol,cycles_lost,cycles_recovered,duplicates,ring_refused,loop_p50_us,loop_p99_us,loop_max_us,unknown_sender,malformed"
        }
        Topic::Events => "time_ns,event,node,slot,table_size,actor",
    }
}

/// Prints until `stop`, the count or the duration. A closed stdout (`| head`) ends the run
/// normally.
pub fn run(cfg: &DumpConfig, stop: &AtomicBool, out: &mut impl Write) -> Result<Summary, IpcError> {
    let ipc = Ipc::new(&cfg.topics, "flextrack-dump")?;
    let end = cfg.duration.map(|d| Instant::now() + d);
    let limit = cfg.count.unwrap_or(u64::MAX);
    let mut summary = Summary::default();
    let mut last_seq = flextrack_shared::payload::NodeSequences::default();
    if cfg.format == Format::Csv && writeln!(out, "{}", header(cfg.topic)).is_err() {
        return Ok(summary);
    }
    macro_rules! drain {
        ($sub:expr, $each:expr) => {{
            let sub = $sub;
            while !stop.load(Ordering::Relaxed)
                && summary.samples < limit
                && end.is_none_or(|e| Instant::now() < e)
            {
                sub.wait(Duration::from_millis(50));
                while let Some(v) = sub.try_receive()? {
                    let r: std::io::Result<()> = $each(&v, &mut summary, &mut *out);
                    if r.is_err() {
                        return Ok(summary);
                    }
                    if summary.samples >= limit {
                        break;
                    }
                }
                if out.flush().is_err() {
                    return Ok(summary);
                }
            }
        }};
    }
    match cfg.topic {
        Topic::Nodes => drain!(
            ipc.node_samples_subscriber()?,
            |b: &flextrack_shared::payload::NodeSamples,
             sm: &mut Summary,
             o: &mut dyn Write|
             -> std::io::Result<()> {
                for s in b.as_slice() {
                    if sm.samples >= limit {
                        break;
                    }
                    sm.sequence_gaps = sm.sequence_gaps.saturating_add(last_seq.missing_before(s));
                    sm.samples += 1;
                    match cfg.format {
                        Format::Csv => writeln!(o, "{}", rows::node_csv(s))?,
                        Format::Json => writeln!(o, "{}", rows::node_json(s))?,
                    }
                }
                Ok(())
            }
        ),
        Topic::Skeleton => drain!(
            ipc.skeleton_subscriber_of(cfg.actor)?,
            |f: &SkeletonFrame, sm: &mut Summary, o: &mut dyn Write| {
                sm.samples += 1;
                skeleton_rows(f, cfg.format, o)
            }
        ),
        Topic::Stats => drain!(
            ipc.statistics_subscriber()?,
            |s: &Statistics, sm: &mut Summary, o: &mut dyn Write| {
                sm.samples += 1;
                stats_rows(s, cfg.format, o)
            }
        ),
        Topic::Events => drain!(
            ipc.table_events_subscriber()?,
            |e: &TableEvent, sm: &mut Summary, o: &mut dyn Write| {
                sm.samples += 1;
                event_row(e, cfg.format, o)
            }
        ),
    }
    Ok(summary)
}

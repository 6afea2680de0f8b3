//! `flextrack-bridge`: carries flextrack's topics from one host's iceoryx2 to another's over
//! Zenoh, so that the recorder, the VMC bridge, the viewer, the retargeter and Python clients
//! run unchanged on a machine that is not the capture PC.
//!
//! - `export` (capture host) subscribes to the topics under its prefix and publishes each
//!   sample under the key `flextrack/<prefix>/<topic>` ([`Topic::suffix`]), listening on a TCP
//!   endpoint.
//! - `import` (any other host) connects to it, subscribes to `flextrack/<remote prefix>/**` and
//!   republishes every sample into its own iceoryx2 under another prefix. It serves the
//!   calibration and node-control request-responses there and forwards them back as Zenoh
//!   queries; the calibration tool's prompts travel back too, so a calibration run on the far
//!   host drives a prompt-following performer on the capture host.
//!
//! Encoding on the wire ([`docs/topics.md`](../../docs/topics.md), "Zenoh"): the payload is the
//! type's own little-endian `repr(C)` bytes (node-sample batches cut after the last used
//! sample); the encoding is `application/octet-stream;<type name>` (e.g.
//! `flextrack.NodeSamples.v3`); the attachment is 16 bytes, the exporter's epoch and a
//! per-topic sequence number ([`Attachment`]), from which the importer counts what a link cut or
//! a restart lost.
//!
//! Both sides are peers with multicast and gossip scouting off: they talk only to the
//! endpoints named on the command line.

mod export;
mod import;

pub use export::{ExportConfig, ExportSummary, export};
pub use import::{ImportConfig, ImportSummary, import};

use bytemuck::{Pod, Zeroable};
use flextrack_ipc::{IpcError, versioned_name as type_name};
use flextrack_shared::payload::{
    CalibrationPrompt, CalibrationRequest, CalibrationResponse, MAX_NODES, NodeCommand,
    NodeCommandResponse, NodeSample, NodeSamples, RigFrame, SkeletonFrame, Statistics, TableEvent,
};
use std::fmt::Debug;

/// First part of every key expression.
pub const KEY_ROOT: &str = "flextrack";

/// Why the bridge stopped.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("zenoh: {what}: {detail}")]
    Zenoh { what: String, detail: String },
    #[error(
        "{0:?} cannot be part of a Zenoh key expression (no '*', '$', '?', '#', empty parts or leading/trailing '/')"
    )]
    BadPrefix(String),
    #[error(
        "{0:?} is not a Zenoh TCP endpoint of the form tcp/ADDR:PORT (e.g. tcp/127.0.0.1:7447)"
    )]
    BadEndpoint(String),
    #[error(
        "{0} is not a loopback address: on a real network the bridge requires Zenoh's user/password authentication (--credentials FILE, the same file on both hosts), or --insecure to carry the topics to anyone who connects (docs/security.md)"
    )]
    Insecure(String),
    #[error("credentials file {path}: {why}")]
    Credentials { path: String, why: String },
}

/// How the bridge's Zenoh link is protected: Zenoh's own user/password authentication
/// (`auth_usrpwd`), or nothing.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LinkSecurity {
    /// A file of `user:password` lines: the listening side accepts any of them (Zenoh's
    /// `dictionary_file`); both sides present the first.
    pub credentials: Option<std::path::PathBuf>,
    /// Carry the topics without authentication even off loopback.
    pub insecure: bool,
}

impl LinkSecurity {
    /// Refuses endpoints off loopback without credentials or `insecure`.
    pub fn check(&self, endpoints: &[String]) -> Result<(), BridgeError> {
        if self.credentials.is_some() || self.insecure {
            return Ok(());
        }
        for e in endpoints {
            let host = e
                .strip_prefix("tcp/")
                .and_then(|r| r.rsplit_once(':'))
                .map_or("", |(h, _)| h.trim_start_matches('[').trim_end_matches(']'));
            let loopback = host == "localhost"
                || host
                    .parse::<std::net::IpAddr>()
                    .is_ok_and(|ip| ip.to_canonical().is_loopback());
            if !loopback {
                return Err(BridgeError::Insecure(e.clone()));
            }
        }
        Ok(())
    }

    /// The first `user:password` of the credentials file (checked: a readable regular file,
    /// not readable by others, at least one line with a user and a password of 8 or more).
    fn first_pair(&self) -> Result<Option<(String, String)>, BridgeError> {
        let Some(path) = &self.credentials else {
            return Ok(None);
        };
        let bad = |why: String| BridgeError::Credentials {
            path: path.display().to_string(),
            why,
        };
        let text =
            flextrack_app::read_input_to_string(path, 64 * 1024).map_err(|e| bad(e.to_string()))?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(path)
                .map_err(|e| bad(e.to_string()))?
                .permissions()
                .mode();
            if mode & 0o077 != 0 {
                return Err(bad(format!(
                    "readable by others (mode {:o}): chmod 600 it",
                    mode & 0o777
                )));
            }
        }
        let line = text
            .lines()
            .map(str::trim)
            .find(|l| !l.is_empty() && !l.starts_with('#'))
            .ok_or_else(|| bad("no user:password line".into()))?;
        let (user, password) = line
            .split_once(':')
            .ok_or_else(|| bad("a line is user:password".into()))?;
        if user.is_empty() || password.len() < 8 {
            return Err(bad("a user, and a password of at least 8 characters".into()));
        }
        if !(user.chars().chain(password.chars()))
            .all(|c| c.is_ascii_graphic() && c != '"' && c != '\\' && c != ':')
        {
            return Err(bad(
                "user and password are printable ASCII without quotes, backslashes or colons"
                    .into(),
            ));
        }
        Ok(Some((user.to_owned(), password.to_owned())))
    }
}

pub(crate) fn zerr(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> BridgeError {
    let what = what.into();
    move |e| BridgeError::Zenoh {
        what,
        detail: e.to_string(),
    }
}

/// A publish-subscribe topic the bridge carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    NodeSamples,
    Skeleton,
    TableEvents,
    Statistics,
    CalibrationCurrent,
    Rig,
    /// The calibration tool's prompts: carried from the importing host back to the capture host.
    Prompts,
}

impl Topic {
    /// Topics carried from the capture host to the importing hosts.
    pub const FORWARD: [Topic; 6] = [
        Topic::NodeSamples,
        Topic::Skeleton,
        Topic::TableEvents,
        Topic::Statistics,
        Topic::CalibrationCurrent,
        Topic::Rig,
    ];

    /// The topic's service name after the prefix; the key expression's last part.
    pub fn suffix(self) -> &'static str {
        match self {
            Topic::NodeSamples => "nodes/samples",
            Topic::Skeleton => "skeleton",
            Topic::TableEvents => "nodes/events",
            Topic::Statistics => "stats",
            Topic::CalibrationCurrent => "calibration/current",
            Topic::Rig => "rig",
            Topic::Prompts => "calibration/prompts",
        }
    }

    pub fn from_suffix(s: &str) -> Option<Topic> {
        Topic::FORWARD
            .into_iter()
            .chain([Topic::Prompts])
            .find(|t| t.suffix() == s)
    }

    /// The iceoryx2 type name of the payload (also the Zenoh encoding's schema).
    pub fn type_name(self) -> &'static str {
        match self {
            Topic::NodeSamples => type_name::<NodeSamples>(),
            Topic::Skeleton => type_name::<SkeletonFrame>(),
            Topic::TableEvents => type_name::<TableEvent>(),
            Topic::Statistics => type_name::<Statistics>(),
            Topic::CalibrationCurrent => type_name::<CalibrationRequest>(),
            Topic::Rig => type_name::<RigFrame>(),
            Topic::Prompts => type_name::<CalibrationPrompt>(),
        }
    }
}

/// The request-responses the importer serves and forwards back as Zenoh queries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Query {
    Calibration,
    NodeControl,
}

impl Query {
    pub fn suffix(self) -> &'static str {
        match self {
            Query::Calibration => "calibration",
            Query::NodeControl => "nodes/control",
        }
    }

    pub fn request_type(self) -> &'static str {
        match self {
            Query::Calibration => type_name::<CalibrationRequest>(),
            Query::NodeControl => type_name::<NodeCommand>(),
        }
    }

    pub fn response_type(self) -> &'static str {
        match self {
            Query::Calibration => type_name::<CalibrationResponse>(),
            Query::NodeControl => type_name::<NodeCommandResponse>(),
        }
    }
}

/// A payload that decoded (`None`: not its size) and that its validator accepts: what crosses
/// the bridge in either direction goes through this before any local program sees it.
pub fn checked<T: flextrack_shared::payload::Validate>(
    v: Option<T>,
) -> Result<T, flextrack_shared::payload::Refusal> {
    let v = v.ok_or(flextrack_shared::payload::Refusal::Length)?;
    v.validate()?;
    Ok(v)
}

/// The answer to a request whose client had already given up when the bridge took it.
pub const EXPIRED: &str =
    "the request's deadline had passed when the capture host's bridge took it: nothing was done";
/// The answer when the capture host's service did not answer in time.
pub const TIMED_OUT: &str =
    "the capture host's service did not answer in time: the action may have happened, read it back";

/// How long the bridge may wait for the local service on behalf of a far client: its own
/// `limit`, and no longer than the client's deadline (on the far host's clock: the hosts'
/// clocks should agree, NTP; otherwise `limit` alone bounds it). `None`: already expired.
pub fn time_left<R: flextrack_shared::payload::Ticketed>(
    req: &R,
    limit: std::time::Duration,
) -> Option<std::time::Duration> {
    let (_, deadline) = req.ticket();
    if deadline == 0 {
        return Some(limit);
    }
    let left = deadline.checked_sub(flextrack_app::unix_ns())?;
    Some(limit.min(std::time::Duration::from_nanos(left)))
}

/// `flextrack/<prefix>/<suffix>`.
pub fn key(prefix: &str, suffix: &str) -> String {
    format!("{KEY_ROOT}/{prefix}/{suffix}")
}

/// Checks that `prefix` can be a chunk sequence of a key expression.
pub fn check_prefix(prefix: &str) -> Result<(), BridgeError> {
    let ok = !prefix.is_empty()
        && prefix
            .split('/')
            .all(|c| !c.is_empty() && !c.contains(['*', '$', '?', '#']));
    if ok {
        Ok(())
    } else {
        Err(BridgeError::BadPrefix(prefix.to_owned()))
    }
}

/// Checks `tcp/HOST:PORT` (the only transport this build carries).
pub fn check_endpoint(e: &str) -> Result<(), BridgeError> {
    let bad = || BridgeError::BadEndpoint(e.to_owned());
    let rest = e.strip_prefix("tcp/").ok_or_else(bad)?;
    let (host, port) = rest.rsplit_once(':').ok_or_else(bad)?;
    if host.is_empty() || port.parse::<u16>().is_err() {
        return Err(bad());
    }
    Ok(())
}

/// The 16-byte attachment of every sample: the exporter's epoch (its start time, ns since the
/// Unix epoch: a new value means the exporter restarted) and the topic's sequence number (from 0
/// at the exporter's start, one per sample it took from iceoryx2). Little-endian.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    pub epoch: u64,
    pub seq: u64,
}

impl Attachment {
    pub const LEN: usize = 16;

    pub fn to_bytes(self) -> [u8; 16] {
        let mut b = [0; 16];
        b[..8].copy_from_slice(&self.epoch.to_le_bytes());
        b[8..].copy_from_slice(&self.seq.to_le_bytes());
        b
    }

    pub fn from_bytes(b: &[u8]) -> Option<Attachment> {
        let b: &[u8; 16] = b.try_into().ok()?;
        let (e, s) = b.split_at(8);
        Some(Attachment {
            epoch: u64::from_le_bytes(e.try_into().ok()?),
            seq: u64::from_le_bytes(s.try_into().ok()?),
        })
    }
}

/// Encoding string of a topic's samples: `application/octet-stream;<type name>`.
pub fn encoding_of(type_name: &str) -> zenoh::bytes::Encoding {
    zenoh::bytes::Encoding::APPLICATION_OCTET_STREAM.with_schema(type_name)
}

/// The type name an encoding names (its schema), if any.
pub fn schema_of(e: &zenoh::bytes::Encoding) -> Option<String> {
    e.to_string().split_once(';').map(|(_, s)| s.to_owned())
}

/// A payload type the bridge carries: its wire bytes and their inverse.
pub trait WireValue: Pod + Zeroable + Debug + Copy + iceoryx2::prelude::ZeroCopySend {
    /// The bytes sent: the whole value by default.
    fn wire_bytes(&self) -> &[u8] {
        bytemuck::bytes_of(self)
    }

    /// The value back from `bytes`; `None` when the length is not one this type can have.
    fn from_wire(bytes: &[u8]) -> Option<Self> {
        bytemuck::try_pod_read_unaligned(bytes).ok()
    }
}

impl WireValue for SkeletonFrame {}
impl WireValue for TableEvent {}
impl WireValue for Statistics {}
impl WireValue for CalibrationRequest {}
impl WireValue for CalibrationResponse {}
impl WireValue for RigFrame {}
impl WireValue for CalibrationPrompt {}
impl WireValue for NodeCommand {}
impl WireValue for NodeCommandResponse {}

/// A node-control answer that refuses the request with `why` (nothing was sent to a node).
pub(crate) fn refused_command(why: &str) -> NodeCommandResponse {
    let mut r = NodeCommandResponse {
        refused: 1,
        ..NodeCommandResponse::default()
    };
    flextrack_shared::payload::put_text(&mut r.message, why);
    r
}

/// Bytes of a node-sample batch before its first sample.
pub const NODE_SAMPLES_HEADER: usize = std::mem::offset_of!(NodeSamples, samples);

/// Node-sample batches are cut after the last used sample (1-3 of the 32 slots are used at
/// 17 nodes): `24 + 96 * count` bytes instead of 3,096.
impl WireValue for NodeSamples {
    fn wire_bytes(&self) -> &[u8] {
        let n = (self.count as usize).min(MAX_NODES);
        let all = bytemuck::bytes_of(self);
        &all[..NODE_SAMPLES_HEADER + n * std::mem::size_of::<NodeSample>()]
    }

    fn from_wire(bytes: &[u8]) -> Option<NodeSamples> {
        let per = std::mem::size_of::<NodeSample>();
        let body = bytes.len().checked_sub(NODE_SAMPLES_HEADER)?;
        if body % per != 0 || body / per > MAX_NODES {
            return None;
        }
        let mut b = NodeSamples::zeroed();
        bytemuck::bytes_of_mut(&mut b)[..bytes.len()].copy_from_slice(bytes);
        (b.count as usize == body / per).then_some(b)
    }
}

/// The Zenoh configuration both sides use: a peer that talks only to the endpoints given
/// (multicast and gossip scouting off), retrying lost connections every 100-500 ms.
pub fn zenoh_config(
    listen: &[String],
    connect: &[String],
    security: &LinkSecurity,
) -> Result<zenoh::Config, BridgeError> {
    security.check(listen)?;
    security.check(connect)?;
    fn list(v: &[String]) -> String {
        let items: Vec<String> = v.iter().map(|e| format!("{e:?}")).collect();
        format!("[{}]", items.join(","))
    }
    let mut c = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"peer\"".to_owned()),
        ("scouting/multicast/enabled", "false".to_owned()),
        ("scouting/gossip/enabled", "false".to_owned()),
        ("listen/endpoints", list(listen)),
        ("connect/endpoints", list(connect)),
        ("connect/timeout_ms", "-1".to_owned()),
        ("connect/exit_on_failure", "false".to_owned()),
        (
            "connect/retry",
            "{period_init_ms: 100, period_max_ms: 500, period_increase_factor: 1.5}".to_owned(),
        ),
    ] {
        c.insert_json5(k, &v)
            .map_err(zerr(format!("config {k} = {v}")))?;
    }
    if let (Some((user, password)), Some(path)) = (security.first_pair()?, &security.credentials) {
        // Checked to need no escaping.
        let json = |s: &str| format!("\"{s}\"");
        for (k, v) in [
            ("transport/auth/usrpwd/user", json(&user)),
            ("transport/auth/usrpwd/password", json(&password)),
            (
                "transport/auth/usrpwd/dictionary_file",
                json(&path.display().to_string()),
            ),
        ] {
            // The values are secret: not in the error.
            c.insert_json5(k, &v)
                .map_err(zerr(format!("config {k} (from the credentials file)")))?;
        }
    }
    Ok(c)
}

/// How many peers the session is connected to.
pub(crate) fn peer_count(session: &zenoh::Session) -> usize {
    use zenoh::Wait;
    session.info().peers_zid().wait().count()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_the_prefix_and_the_service_names() {
        let t = flextrack_shared::payload::Topics::new("studio");
        for topic in Topic::FORWARD.into_iter().chain([Topic::Prompts]) {
            let service = format!("studio/{}", topic.suffix());
            assert!(
                [
                    t.node_samples(),
                    t.skeleton(),
                    t.table_events(),
                    t.statistics(),
                    t.calibration_current(),
                    t.rig(),
                    t.calibration_prompts()
                ]
                .contains(&service),
                "{service}"
            );
            assert_eq!(Topic::from_suffix(topic.suffix()), Some(topic));
        }
        assert_eq!(
            format!("studio/{}", Query::Calibration.suffix()),
            t.calibration()
        );
        assert_eq!(
            format!("studio/{}", Query::NodeControl.suffix()),
            t.node_control()
        );
        assert_eq!(key("studio", "skeleton"), "flextrack/studio/skeleton");
        assert_eq!(Topic::from_suffix("nodes/other"), None);
    }

    #[test]
    fn prefixes_and_endpoints_are_checked() {
        assert!(check_prefix("flextrack").is_ok());
        assert!(check_prefix("site/a").is_ok());
        for bad in ["", "a/*", "a//b", "/a", "x$y", "q?", "h#"] {
            assert!(check_prefix(bad).is_err(), "{bad}");
        }
        assert!(check_endpoint("tcp/127.0.0.1:7447").is_ok());
        assert!(check_endpoint("tcp/localhost:7447").is_ok());
        for bad in [
            "127.0.0.1:7447",
            "udp/127.0.0.1:1",
            "tcp/127.0.0.1",
            "tcp/:1",
            "tcp/h:99999",
        ] {
            assert!(check_endpoint(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn node_sample_batches_travel_cut_and_come_back_whole() {
        let mut b = NodeSamples::zeroed();
        b.batch = 77;
        for i in 0..3u16 {
            let _ = b.push(NodeSample {
                slot: i,
                sequence: u64::from(i) * 10,
                ..NodeSample::default()
            });
        }
        let wire = b.wire_bytes().to_vec();
        assert_eq!(wire.len(), 24 + 3 * std::mem::size_of::<NodeSample>());
        let back = NodeSamples::from_wire(&wire).expect("decodes");
        assert_eq!(bytemuck::bytes_of(&back), bytemuck::bytes_of(&b));
        // A count that disagrees with the length, a torn sample, too many samples: refused.
        let mut lying = wire.clone();
        lying[16] = 5;
        assert!(NodeSamples::from_wire(&lying).is_none());
        assert!(NodeSamples::from_wire(&wire[..wire.len() - 1]).is_none());
        assert!(NodeSamples::from_wire(&wire[..10]).is_none());
        let full = vec![0u8; 24 + 33 * std::mem::size_of::<NodeSample>()];
        assert!(NodeSamples::from_wire(&full).is_none());
    }

    #[test]
    fn other_payloads_must_have_their_exact_size() {
        let f = SkeletonFrame::zeroed();
        let wire = f.wire_bytes();
        assert_eq!(wire.len(), std::mem::size_of::<SkeletonFrame>());
        assert!(SkeletonFrame::from_wire(wire).is_some());
        assert!(SkeletonFrame::from_wire(&wire[1..]).is_none());
        assert!(Statistics::from_wire(wire).is_none());
    }

    #[test]
    fn attachments_round_trip_and_encodings_name_the_type() {
        let a = Attachment {
            epoch: 1_700_000_000_000_000_000,
            seq: 42,
        };
        assert_eq!(Attachment::from_bytes(&a.to_bytes()), Some(a));
        assert_eq!(Attachment::from_bytes(&[0; 15]), None);
        let e = encoding_of("flextrack.NodeSamples.v2");
        assert_eq!(schema_of(&e).as_deref(), Some("flextrack.NodeSamples.v2"));
        assert_eq!(
            e.to_string(),
            "application/octet-stream;flextrack.NodeSamples.v2"
        );
    }

    #[test]
    fn off_loopback_the_link_needs_credentials_or_insecure() {
        let open = LinkSecurity::default();
        let lo = vec!["tcp/127.0.0.1:7447".to_owned(), "tcp/[::1]:7447".to_owned()];
        assert!(open.check(&lo).is_ok());
        assert!(open.check(&["tcp/localhost:7447".to_owned()]).is_ok());
        for far in [
            "tcp/0.0.0.0:7447",
            "tcp/192.0.2.1:7447",
            "tcp/capture-host:7447",
        ] {
            let e = open.check(&[far.to_owned()]).expect_err(far);
            assert!(e.to_string().contains("--credentials"), "{e}");
        }
        let insecure = LinkSecurity {
            insecure: true,
            ..LinkSecurity::default()
        };
        assert!(insecure.check(&["tcp/0.0.0.0:7447".to_owned()]).is_ok());
    }

    #[test]
    fn a_credentials_file_is_checked_before_zenoh_sees_it() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("ft-bridge-cred-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let write = |name: &str, text: &str, mode: u32| {
            let p = dir.join(name);
            std::fs::write(&p, text).unwrap();
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
            LinkSecurity {
                credentials: Some(p),
                insecure: false,
            }
        };
        let good = write("good", "# studio\nstage:correct-horse-battery\n", 0o600);
        assert_eq!(
            good.first_pair().unwrap(),
            Some(("stage".into(), "correct-horse-battery".into()))
        );
        assert!(zenoh_config(&["tcp/0.0.0.0:7447".into()], &[], &good).is_ok());
        for (name, text, mode, why) in [
            (
                "open",
                "stage:correct-horse-battery\n",
                0o644,
                "readable by others",
            ),
            ("short", "stage:short\n", 0o600, "at least 8"),
            ("empty", "# nothing\n", 0o600, "no user:password"),
            ("quote", "stage:pass\"word123\n", 0o600, "printable ASCII"),
        ] {
            let e = write(name, text, mode).first_pair().expect_err(name);
            assert!(e.to_string().contains(why), "{name}: {e}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

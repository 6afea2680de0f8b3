//! SlimeVR trackers as nodes (`--slimevr-accept`): the server side of SlimeVR's tracker UDP
//! protocol (`flextrack_shared::slimevr`, docs/slimevr.md), in its own thread.
//!
//! Trackers push; nothing here waits on the query loop or slows it. A tracker's handshake is
//! answered only when its MAC is accepted (`--slimevr-accept all`, or a file of MACs); a
//! refused one is named once in the log and in the table events and never answered. Each
//! sensor a tracker reports (sensor info, acknowledged) becomes a node of the inquiry table,
//! addressed by MAC and sensor id ([`NodeAddr::slimevr`]); its rotation and acceleration become
//! one [`NodeSample`] (quaternion w-x-y-z `world_from_sensor`, the specific force in g in the
//! sensor frame, as a JY901 node's) handed to the query loop through the table's `pushed` ring,
//! which publishes it and feeds the skeleton like its own. Per tracker: packet numbers (0 or
//! higher than the last, else the datagram is dropped; reset by a handshake), a heartbeat and a
//! ping every 500 ms; a tracker silent for `stale_after` is forgotten (its sensors leave the
//! table through detection's stale rule, as any node's).

use crate::ServiceError;
use crate::table::Table;
use flextrack_app::unix_ns;
use flextrack_shared::math::{Rotation, quat_to_wxyz_f32};
use flextrack_shared::payload::{
    DeviceInfo, MAX_NODES, NO_SLOT, NodeAddr, NodeSample, PROTOCOL_SLIMEVR, format_mac, parse_mac,
    sample_flags, table_event,
};
use flextrack_shared::slimevr::{self as sv, Handshake, Packet};
use std::collections::{HashMap, HashSet};
use std::net::{SocketAddr, SocketAddrV4, UdpSocket};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Who may join.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Accept {
    /// Every tracker (loopback tests, a trusted network).
    All,
    /// These MACs only.
    Only(HashSet<[u8; 6]>),
}

impl Accept {
    /// `all`, or a file of MACs (one per line, `02:5E:00:00:00:01`; `#` starts a comment).
    pub fn from_arg(s: &str) -> Result<Accept, String> {
        if s == "all" {
            return Ok(Accept::All);
        }
        let text = std::fs::read_to_string(Path::new(s))
            .map_err(|e| format!("--slimevr-accept {s}: {e} (give `all` or a file of MACs)"))?;
        let mut macs = HashSet::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let mac = parse_mac(line).ok_or_else(|| {
                format!("{s}:{}: {line:?} is not a MAC (02:5E:00:00:00:01)", n + 1)
            })?;
            macs.insert(mac);
        }
        Ok(Accept::Only(macs))
    }

    fn admits(&self, mac: Option<[u8; 6]>) -> bool {
        match (self, mac) {
            (Accept::All, _) => true,
            (Accept::Only(set), Some(m)) => set.contains(&m),
            (Accept::Only(_), None) => false,
        }
    }
}

/// `--slimevr-*`.
#[derive(Debug, Clone)]
pub struct SlimeConfig {
    /// Where the server listens (`--slimevr-bind`, port `--slimevr-port`, 6969).
    pub bind: SocketAddrV4,
    pub accept: Accept,
}

/// Sensors per tracker the service keeps (SlimeVR trackers carry one or two; extensions up
/// to a few).
const SENSORS: usize = 8;
/// Keep-alive to every tracker (the firmware drops the connection after 3 s of silence).
const KEEPUP_EVERY: Duration = Duration::from_millis(500);
/// A rotation waits this long for the acceleration that follows it (same bundle, or the next
/// datagram when the tracker does not bundle) before it goes out alone.
const ACCEL_WAIT: Duration = Duration::from_millis(3);
/// Refused MACs remembered (each named once).
const REFUSED_KEPT: usize = 1024;

/// Opens the server's socket.
pub fn open(cfg: &SlimeConfig) -> Result<UdpSocket, ServiceError> {
    let s = UdpSocket::bind(cfg.bind).map_err(|e| {
        ServiceError::io(
            format!(
                "binding the SlimeVR socket to {} (--slimevr-bind/--slimevr-port)",
                cfg.bind
            ),
            e,
        )
    })?;
    s.set_read_timeout(Some(Duration::from_millis(1)))
        .map_err(|e| ServiceError::io("setting the SlimeVR socket's timeout", e))?;
    Ok(s)
}

#[derive(Debug, Default, Clone, Copy)]
struct SensorState {
    /// Its slot in the table, once its sensor info was acknowledged.
    slot: Option<usize>,
    /// A rotation waiting for its acceleration.
    pending: Option<(Rotation, u64, Instant)>,
    /// Its IMU type (from its sensor info; the handshake names sensor 0's only).
    imu: u8,
}

struct Tracker {
    mac: [u8; 6],
    handshake: Handshake,
    last_number: Option<u64>,
    last_seen: Instant,
    last_keepup: Instant,
    ping: Option<(u32, Instant)>,
    sensors: [SensorState; SENSORS],
    /// What the statistics show of it.
    device: DeviceInfo,
}

/// A handshake as the statistics show it.
fn device_of(h: &Handshake) -> DeviceInfo {
    let mut d = DeviceInfo {
        board: h.board.clamp(0, 255) as u8,
        imu: h.imu.clamp(0, 255) as u8,
        mcu: h.mcu.clamp(0, 255) as u8,
        battery_pct: u8::MAX,
        protocol_version: h.protocol.clamp(0, 255) as u8,
        ..DeviceInfo::default()
    };
    // Printable ASCII only (the validator wants UTF-8; a tracker may send anything).
    let fw = h.firmware();
    let max = d.firmware.len() - 1;
    for (slot, b) in d
        .firmware
        .iter_mut()
        .zip(fw.bytes().filter(|b| b.is_ascii_graphic()).take(max))
    {
        *slot = b;
    }
    d
}

/// What the receiver counts (logged every `log_every` and at the end).
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct SlimeCounts {
    pub datagrams: u64,
    pub samples: u64,
    pub malformed: u64,
    pub stale_numbers: u64,
    pub unknown_senders: u64,
    pub refused: u64,
    pub dropped_full: u64,
}

/// The receiver's state (a struct so that tests drive it without a thread).
pub struct Receiver<'a> {
    table: &'a Table,
    events: Option<&'a crate::detect::TableEvents>,
    accept: Accept,
    stale_after: Duration,
    trackers: HashMap<SocketAddr, Tracker>,
    refused: HashSet<[u8; 6]>,
    pub counts: SlimeCounts,
    out: Vec<(SocketAddr, Vec<u8>)>,
}

impl<'a> Receiver<'a> {
    pub fn new(
        table: &'a Table,
        events: Option<&'a crate::detect::TableEvents>,
        accept: Accept,
        stale_after: Duration,
    ) -> Receiver<'a> {
        Receiver {
            table,
            events,
            accept,
            stale_after,
            trackers: HashMap::new(),
            refused: HashSet::new(),
            counts: SlimeCounts::default(),
            out: Vec::new(),
        }
    }

    /// Datagrams to send (to the tracker that is to get them), in order; taken by the caller.
    pub fn take_out(&mut self) -> Vec<(SocketAddr, Vec<u8>)> {
        std::mem::take(&mut self.out)
    }

    fn event(&self, addr: NodeAddr, slot: u16, kind: u8, detail: u8) {
        if let Some(p) = self.events {
            p.publish(addr, slot, (kind, detail), self.table.active_count());
        }
    }

    /// One datagram from `from`, received at `now`.
    pub fn handle(&mut self, from: SocketAddr, buf: &[u8], now: Instant) {
        self.counts.datagrams += 1;
        let d = match sv::parse(buf) {
            Ok(d) => d,
            Err(e) => {
                self.counts.malformed += 1;
                tracing::debug!("slimevr: {from}: {e}");
                return;
            }
        };
        if d.kind == sv::to_server::HANDSHAKE {
            if let Some(Ok(Packet::Handshake(h))) = d.packets().next() {
                self.handshake(from, h, now);
            } else {
                self.counts.malformed += 1;
            }
            return;
        }
        let Some(t) = self.trackers.get_mut(&from) else {
            // Never answered: a tracker joins by its handshake.
            self.counts.unknown_senders += 1;
            return;
        };
        if d.number != 0 && t.last_number.is_some_and(|l| d.number <= l) {
            self.counts.stale_numbers += 1;
            return;
        }
        if d.number != 0 {
            t.last_number = Some(d.number);
        }
        t.last_seen = now;
        for p in d.packets() {
            match p {
                Ok(p) => self.packet(from, p, now),
                Err(e) => {
                    self.counts.malformed += 1;
                    tracing::debug!("slimevr: {from}: {e}");
                }
            }
        }
        if let Some(t) = self.trackers.get(&from) {
            let seen_ns = self.table.now_ns();
            for s in t.sensors.iter().filter_map(|s| s.slot) {
                self.table.slot(s).seen(seen_ns);
            }
        }
    }

    fn handshake(&mut self, from: SocketAddr, h: Handshake, now: Instant) {
        // No MAC (cut short, or all zeros): the tracker already at that address, as SlimeVR's
        // server keeps it (its numbering starts again, its sensors stay).
        if h.mac.is_none()
            && let Some(t) = self.trackers.get_mut(&from)
        {
            t.last_number = None;
            t.last_seen = now;
            self.out.push((from, sv::handshake_reply().to_vec()));
            return;
        }
        if !self.accept.admits(h.mac) {
            self.counts.refused += 1;
            let mac = h.mac.unwrap_or([0; 6]);
            if self.refused.len() < REFUSED_KEPT && self.refused.insert(mac) {
                tracing::warn!(
                    "slimevr: tracker {} at {from} is not accepted (--slimevr-accept; `flextrack-nodes accept {}` lets it in): not answered",
                    h.mac
                        .map_or_else(|| "without a MAC".to_owned(), |m| format_mac(&m)),
                    format_mac(&mac)
                );
                self.event(NodeAddr::slimevr(mac, 0), NO_SLOT, table_event::REFUSED, 0);
            }
            return;
        }
        // Accepted without a MAC (`all`): one made from its IPv4 address, locally administered.
        let mac = h.mac.unwrap_or_else(|| match from {
            SocketAddr::V4(a) => {
                let o = a.ip().octets();
                [0x06, 0x00, o[0], o[1], o[2], o[3]]
            }
            SocketAddr::V6(_) => [0x06, 0, 0, 0, 0, 0],
        });
        // A tracker that moved (new address, same MAC) keeps its sensors' slots.
        let moved = self
            .trackers
            .iter()
            .find(|(a, t)| **a != from && t.mac == mac)
            .map(|(a, _)| *a);
        let sensors = moved
            .and_then(|a| self.trackers.remove(&a))
            .or_else(|| self.trackers.remove(&from))
            .map_or([SensorState::default(); SENSORS], |t| t.sensors);
        if !(sv::PROTOCOL_MIN..=sv::PROTOCOL_MAX).contains(&h.protocol) {
            tracing::warn!(
                "slimevr: tracker {} sends protocol {} (known: {}..={}): read as the nearest",
                format_mac(&mac),
                h.protocol,
                sv::PROTOCOL_MIN,
                sv::PROTOCOL_MAX
            );
        }
        tracing::info!(
            "slimevr: tracker {} at {from}: firmware {} (protocol {}), board {}, IMU {}, MCU {}",
            format_mac(&mac),
            h.firmware(),
            h.protocol,
            h.board,
            h.imu,
            h.mcu
        );
        self.trackers.insert(
            from,
            Tracker {
                mac,
                handshake: h,
                // Numbering starts again with a handshake.
                last_number: None,
                last_seen: now,
                last_keepup: now,
                ping: None,
                sensors,
                device: device_of(&h),
            },
        );
        self.out.push((from, sv::handshake_reply().to_vec()));
    }

    fn packet(&mut self, from: SocketAddr, p: Packet<'_>, now: Instant) {
        let Some(t) = self.trackers.get_mut(&from) else {
            return;
        };
        match p {
            Packet::SensorInfo(info) => {
                self.out
                    .push((from, sv::sensor_info_ack(info.sensor, info.status).to_vec()));
                let k = usize::from(info.sensor);
                if k >= SENSORS || info.status != sv::sensor_status::OK {
                    return;
                }
                if t.sensors[k].slot.is_none() {
                    let addr = NodeAddr::slimevr(t.mac, info.sensor);
                    match self.table.add_node(addr) {
                        Some(slot) => {
                            t.sensors[k].slot = Some(slot);
                            t.sensors[k].imu = info.imu;
                            self.table.slot(slot).set_protocol(PROTOCOL_SLIMEVR);
                            tracing::info!(
                                "node {addr} joined (SlimeVR sensor, IMU {}, slot {slot}, {} in the table)",
                                info.imu,
                                self.table.active_count()
                            );
                            self.event(addr, slot as u16, table_event::ADDED, 0);
                            self.store_device(from);
                        }
                        None => tracing::warn!(
                            "slimevr: node {addr}: the table is full ({MAX_NODES} nodes)"
                        ),
                    }
                }
            }
            Packet::Rotation {
                sensor,
                data_type: sv::ROTATION_NORMAL,
                world_from_sensor,
            } => {
                let k = usize::from(sensor);
                if k >= SENSORS || t.sensors[k].slot.is_none() {
                    return;
                }
                // A rotation still waiting goes out alone.
                self.flush_sensor(from, k);
                if let Some(t) = self.trackers.get_mut(&from) {
                    t.sensors[k].pending = Some((world_from_sensor, unix_ns(), now));
                }
            }
            Packet::Acceleration {
                sensor,
                linear_mps2,
            } => {
                let k = usize::from(sensor);
                if k >= SENSORS {
                    return;
                }
                let protocol = t.handshake.protocol;
                if let Some((q, rx_ns, _)) = t.sensors[k].pending.take() {
                    let acc = sv::acceleration_in_body_frame(protocol, linear_mps2);
                    self.emit(from, k, q, Some(acc), rx_ns);
                }
            }
            Packet::RotationAcceleration {
                sensor,
                world_from_sensor,
                linear_mps2,
            } => {
                let k = usize::from(sensor);
                if k >= SENSORS || t.sensors[k].slot.is_none() {
                    return;
                }
                let protocol = t.handshake.protocol;
                self.flush_sensor(from, k);
                let acc = sv::acceleration_in_body_frame(protocol, linear_mps2);
                self.emit(from, k, world_from_sensor, Some(acc), unix_ns());
            }
            Packet::FeatureFlags(_) => {
                let flags =
                    (1 << sv::server_feature::BUNDLE) | (1 << sv::server_feature::BUNDLE_COMPACT);
                self.out.push((from, sv::feature_flags(flags).to_vec()));
            }
            Packet::Ping { id } => {
                if let Some((sent, at)) = t.ping
                    && sent == id
                {
                    tracing::trace!("slimevr: {from}: round trip {:?}", now - at);
                    t.ping = None;
                }
            }
            Packet::Battery { voltage, level } => {
                // As SlimeVR's server: a plausible voltage means the level is real.
                let pct = match voltage {
                    Some(v) if !(2.0..6.0).contains(&v) => u8::MAX,
                    _ => (level * 100.0).round().clamp(0.0, 100.0) as u8,
                };
                t.device.battery_pct = pct;
                self.store_device(from);
            }
            Packet::SignalStrength { rssi_dbm, .. } => {
                t.device.rssi_dbm = rssi_dbm;
                self.store_device(from);
            }
            Packet::UserAction { action } => {
                tracing::info!(
                    "slimevr: tracker {}: user action {action}",
                    format_mac(&t.mac)
                );
                let mac = t.mac;
                self.event(
                    NodeAddr::slimevr(mac, 0),
                    NO_SLOT,
                    table_event::USER_ACTION,
                    action,
                );
            }
            Packet::Error { sensor, code } => {
                tracing::warn!(
                    "slimevr: tracker {} sensor {sensor}: error {code}",
                    format_mac(&t.mac)
                );
            }
            _ => {}
        }
    }

    /// The tracker's description (with each sensor's own IMU type) into its sensors' slots.
    fn store_device(&self, from: SocketAddr) {
        let Some(t) = self.trackers.get(&from) else {
            return;
        };
        for s in &t.sensors {
            if let Some(slot) = s.slot {
                let d = DeviceInfo {
                    imu: s.imu,
                    ..t.device
                };
                self.table.slot(slot).device().store(&d);
            }
        }
    }

    fn flush_sensor(&mut self, from: SocketAddr, k: usize) {
        let pending = self
            .trackers
            .get_mut(&from)
            .and_then(|t| t.sensors[k].pending.take());
        if let Some((q, rx_ns, _)) = pending {
            self.emit(from, k, q, None, rx_ns);
        }
    }

    /// A sample of sensor `k` of the tracker at `from` to the query loop.
    fn emit(
        &mut self,
        from: SocketAddr,
        k: usize,
        q: Rotation,
        acc_mps2: Option<[f32; 3]>,
        rx_ns: u64,
    ) {
        let Some(t) = self.trackers.get(&from) else {
            return;
        };
        let Some(slot) = t.sensors[k].slot else {
            return;
        };
        let mut s = NodeSample {
            addr: NodeAddr::slimevr(t.mac, k as u8),
            receive_time_ns: rx_ns,
            // SlimeVR sends no sample time: the receive time is the best there is.
            sample_time_ns: rx_ns,
            quat_wxyz: quat_to_wxyz_f32(&q),
            slot: slot as u16,
            flags: sample_flags::HAS_QUATERNION,
            ..NodeSample::default()
        };
        if let Some(a) = acc_mps2 {
            s.acc_g = sv::specific_force_g(&q, a);
            s.flags |= sample_flags::HAS_ACCELERATION;
        }
        if self.table.pushed.push(&s) {
            self.counts.samples += 1;
        } else {
            self.counts.dropped_full += 1;
        }
    }

    /// Housekeeping at `now`: rotations that waited long enough for an acceleration go out,
    /// keep-alives and pings go to every tracker, silent trackers are forgotten.
    pub fn tick(&mut self, now: Instant) {
        while let Some(m) = self.table.accept.pop() {
            let b = m.to_be_bytes();
            let mac = [b[2], b[3], b[4], b[5], b[6], b[7]];
            if let Accept::Only(set) = &mut self.accept
                && set.insert(mac)
            {
                tracing::info!(
                    "slimevr: tracker {} accepted (flextrack-nodes accept)",
                    format_mac(&mac)
                );
            }
            // Named again should it ever be refused again.
            self.refused.remove(&mac);
        }
        let addrs: Vec<SocketAddr> = self.trackers.keys().copied().collect();
        for a in addrs {
            for k in 0..SENSORS {
                let waited = self
                    .trackers
                    .get(&a)
                    .and_then(|t| t.sensors[k].pending)
                    .is_some_and(|p| now - p.2 >= ACCEL_WAIT);
                if waited {
                    self.flush_sensor(a, k);
                }
            }
            let Some(t) = self.trackers.get_mut(&a) else {
                continue;
            };
            if now - t.last_seen > self.stale_after {
                tracing::info!(
                    "slimevr: tracker {} at {a} silent for more than {:?}: forgotten",
                    format_mac(&t.mac),
                    self.stale_after
                );
                self.trackers.remove(&a);
                continue;
            }
            if now - t.last_keepup >= KEEPUP_EVERY {
                t.last_keepup = now;
                let id = (unix_ns() as u32) | 1;
                t.ping = Some((id, now));
                self.out.push((a, sv::heartbeat().to_vec()));
                self.out.push((a, sv::ping(id).to_vec()));
            }
        }
    }
}

/// The receiver thread: until `stop`.
pub fn run(
    socket: &UdpSocket,
    table: &Table,
    events: &crate::detect::TableEvents,
    accept: Accept,
    stale_after: Duration,
    stop: &AtomicBool,
) -> Result<(), ServiceError> {
    table.slimevr_on.store(true, Ordering::Relaxed);
    let mut rx = Receiver::new(table, Some(events), accept, stale_after);
    let mut buf = [0u8; 2048];
    let mut last_tick = Instant::now();
    let mut last_log = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        match socket.recv_from(&mut buf) {
            Ok((n, from)) => rx.handle(from, &buf[..n], Instant::now()),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) => tracing::debug!("slimevr: receive: {e}"),
        }
        let now = Instant::now();
        if now - last_tick >= Duration::from_millis(1) {
            rx.tick(now);
            last_tick = now;
        }
        for (to, d) in rx.take_out() {
            if let Err(e) = socket.send_to(&d, to) {
                tracing::debug!("slimevr: sending to {to}: {e}");
            }
        }
        if now - last_log >= Duration::from_secs(10) {
            last_log = now;
            let c = rx.counts;
            if c.datagrams > 0 {
                tracing::info!(
                    "slimevr: {} datagrams, {} samples, {} malformed, {} stale numbers, {} from unknown senders, {} refused handshakes",
                    c.datagrams,
                    c.samples,
                    c.malformed,
                    c.stale_numbers,
                    c.unknown_senders,
                    c.refused
                );
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use flextrack_shared::math::quat_from_wxyz_f32;
    use flextrack_shared::slimevr::{SensorInfo, put_bundled, put_header, put_rotation};
    use nalgebra::UnitQuaternion;

    fn handshake_from(mac: [u8; 6]) -> Vec<u8> {
        let h = Handshake {
            board: 22,
            imu: 10,
            mcu: 1,
            protocol: 22,
            mac: Some(mac),
            ..Handshake::default()
        };
        let mut b = Vec::new();
        put_header(&mut b, sv::to_server::HANDSHAKE, 0);
        sv::put_handshake(&mut b, &h);
        b
    }

    fn info(number: u64, sensor: u8) -> Vec<u8> {
        let mut b = Vec::new();
        put_header(&mut b, sv::to_server::SENSOR_INFO, number);
        sv::put_sensor_info(
            &mut b,
            &SensorInfo {
                sensor,
                status: sv::sensor_status::OK,
                imu: 10,
                config: Some(0),
                position: Some(0),
                data_type: Some(0),
            },
        );
        b
    }

    fn rotation_and_accel(number: u64, sensor: u8, q: &Rotation, lin: [f32; 3]) -> Vec<u8> {
        let mut b = Vec::new();
        put_header(&mut b, sv::to_server::BUNDLE, number);
        put_bundled(&mut b, sv::to_server::ROTATION_DATA, |b| {
            put_rotation(b, sensor, q)
        });
        put_bundled(&mut b, sv::to_server::ACCELERATION, |b| {
            sv::put_acceleration(b, sensor, lin)
        });
        b
    }

    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }

    fn drain(t: &Table) -> Vec<NodeSample> {
        std::iter::from_fn(|| t.pushed.pop()).collect()
    }

    const MAC: [u8; 6] = [0x02, 0x5E, 0, 0, 0, 7];

    /// A tracker that shook hands and reported sensor 0.
    fn joined(t: &Table) -> Receiver<'_> {
        let mut rx = Receiver::new(t, None, Accept::All, Duration::from_secs(1));
        let now = Instant::now();
        rx.handle(addr(5000), &handshake_from(MAC), now);
        let out = rx.take_out();
        assert_eq!(out.len(), 1);
        assert_eq!(
            sv::parse_from_server(&out[0].1),
            sv::FromServer::HandshakeReply
        );
        rx.handle(addr(5000), &info(1, 0), now);
        let out = rx.take_out();
        assert_eq!(
            sv::parse_from_server(&out[0].1),
            sv::FromServer::SensorInfoAck {
                sensor: 0,
                status: 1
            }
        );
        assert!(t.find_node(NodeAddr::slimevr(MAC, 0)).is_some());
        rx
    }

    #[test]
    fn a_tracker_held_in_known_orientations_gives_its_rotation_and_the_specific_force() {
        let t = Table::new();
        let mut rx = joined(&t);
        let now = Instant::now();
        // Turned 90 deg about z (flat), then rolled 90 deg about x (on its side), still.
        let yaw = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let side = UnitQuaternion::from_euler_angles(std::f64::consts::FRAC_PI_2, 0.0, 0.0);
        rx.handle(addr(5000), &rotation_and_accel(2, 0, &yaw, [0.0; 3]), now);
        rx.handle(addr(5000), &rotation_and_accel(3, 0, &side, [0.0; 3]), now);
        let s = drain(&t);
        assert_eq!(s.len(), 2);
        assert!(quat_from_wxyz_f32(s[0].quat_wxyz).angle_to(&yaw) < 1e-5);
        let close = |a: [f32; 3], b: [f32; 3]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5);
        assert!(close(s[0].acc_g, [0.0, 0.0, 1.0]), "{:?}", s[0].acc_g);
        // On its side: the world's up is the sensor's +y.
        assert!(close(s[1].acc_g, [0.0, 1.0, 0.0]), "{:?}", s[1].acc_g);
        assert!(
            s.iter()
                .all(|s| s.has(sample_flags::HAS_ACCELERATION)
                    && s.addr == NodeAddr::slimevr(MAC, 0))
        );
    }

    #[test]
    fn stale_numbers_bad_quaternions_lying_bundles_and_strangers_are_counted_and_dropped() {
        let t = Table::new();
        let mut rx = joined(&t);
        let now = Instant::now();
        let q = Rotation::identity();
        rx.handle(addr(5000), &rotation_and_accel(10, 0, &q, [0.0; 3]), now);
        // From the past, and a repeat: dropped whole.
        rx.handle(addr(5000), &rotation_and_accel(9, 0, &q, [0.0; 3]), now);
        rx.handle(addr(5000), &rotation_and_accel(10, 0, &q, [0.0; 3]), now);
        assert_eq!(rx.counts.stale_numbers, 2);
        assert_eq!(drain(&t).len(), 1);
        // NaN and zero quaternions.
        for bad in [[f32::NAN, 0.0, 0.0, 1.0], [0.0; 4], [0.0, 0.0, 0.0, 3.0]] {
            let mut b = Vec::new();
            put_header(
                &mut b,
                sv::to_server::ROTATION_DATA,
                11 + rx.counts.malformed,
            );
            b.extend_from_slice(&[0, 1]);
            for v in bad {
                b.extend_from_slice(&v.to_be_bytes());
            }
            b.push(0);
            rx.handle(addr(5000), &b, now);
        }
        assert_eq!(rx.counts.malformed, 3);
        // A bundle whose inner length lies, a short header, an unknown type, an oversized
        // datagram of garbage.
        let mut lie = Vec::new();
        put_header(&mut lie, sv::to_server::BUNDLE, 20);
        lie.extend_from_slice(&[0x40, 0x00, 0, 0, 0, 17, 1, 2]);
        rx.handle(addr(5000), &lie, now);
        rx.handle(addr(5000), &[0, 0, 0], now);
        let mut unknown = Vec::new();
        put_header(&mut unknown, 77, 21);
        rx.handle(addr(5000), &unknown, now);
        let garbage: Vec<u8> = (0..1500u32).map(|k| (k * 31 % 251) as u8).collect();
        // (From a stranger: from the tracker its number would be taken as the newest.)
        rx.handle(addr(6001), &garbage, now);
        // A sensor id beyond what a tracker carries: no node.
        rx.handle(addr(5000), &info(22, 200), now);
        rx.handle(addr(5000), &rotation_and_accel(23, 200, &q, [0.0; 3]), now);
        assert_eq!(t.active_count(), 1);
        assert!(drain(&t).is_empty());
        // Not shaken hands: never answered, nothing read.
        rx.take_out();
        rx.handle(addr(6000), &info(1, 0), now);
        rx.handle(addr(6000), &rotation_and_accel(2, 0, &q, [0.0; 3]), now);
        assert!(rx.take_out().is_empty());
        assert_eq!(rx.counts.unknown_senders, 3);
        assert!(drain(&t).is_empty());
    }

    #[test]
    fn two_sensors_on_one_tracker_are_two_nodes() {
        let t = Table::new();
        let mut rx = joined(&t);
        let now = Instant::now();
        rx.handle(addr(5000), &info(2, 1), now);
        assert_eq!(t.active_count(), 2);
        // Each sensor's slot carries the tracker's description with its own IMU type.
        for k in 0..2 {
            let i = t.find_node(NodeAddr::slimevr(MAC, k)).unwrap();
            let d = t.slot(i).device().load();
            assert_eq!((d.imu, d.board, d.protocol_version), (10, 22, 22));
            assert_eq!(t.slot(i).protocol(), PROTOCOL_SLIMEVR);
        }
        let a = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5);
        let b = UnitQuaternion::from_euler_angles(0.0, 0.0, -0.5);
        // One bundle, both sensors (as the firmware's SensorManager sends them).
        let mut d = Vec::new();
        put_header(&mut d, sv::to_server::BUNDLE, 3);
        put_bundled(&mut d, sv::to_server::ROTATION_DATA, |x| {
            put_rotation(x, 0, &a)
        });
        put_bundled(&mut d, sv::to_server::ACCELERATION, |x| {
            sv::put_acceleration(x, 0, [0.0; 3])
        });
        put_bundled(&mut d, sv::to_server::ROTATION_DATA, |x| {
            put_rotation(x, 1, &b)
        });
        put_bundled(&mut d, sv::to_server::ACCELERATION, |x| {
            sv::put_acceleration(x, 1, [0.0; 3])
        });
        rx.handle(addr(5000), &d, now);
        let s = drain(&t);
        assert_eq!(s.len(), 2);
        assert_eq!(s[0].addr, NodeAddr::slimevr(MAC, 0));
        assert_eq!(s[1].addr, NodeAddr::slimevr(MAC, 1));
        assert!(quat_from_wxyz_f32(s[1].quat_wxyz).angle_to(&b) < 1e-5);
        assert_ne!(s[0].slot, s[1].slot);
        // A rotation whose acceleration never comes goes out alone after the wait.
        let mut r = Vec::new();
        put_header(&mut r, sv::to_server::ROTATION_DATA, 4);
        put_rotation(&mut r, 1, &a);
        rx.handle(addr(5000), &r, now);
        assert!(drain(&t).is_empty());
        rx.tick(now + ACCEL_WAIT);
        let s = drain(&t);
        assert_eq!(s.len(), 1);
        assert!(!s[0].has(sample_flags::HAS_ACCELERATION));
    }

    #[test]
    fn a_handshake_flood_joins_nobody_and_names_each_mac_once() {
        let t = Table::new();
        let only: HashSet<[u8; 6]> = [MAC].into_iter().collect();
        let mut rx = Receiver::new(&t, None, Accept::Only(only), Duration::from_secs(1));
        let now = Instant::now();
        for k in 0..5000u32 {
            let b = k.to_be_bytes();
            let mac = [0x0A, 0, b[0], b[1], b[2], b[3]];
            rx.handle(addr(7000), &handshake_from(mac), now);
            rx.handle(addr(7000), &handshake_from(mac), now);
        }
        assert_eq!(rx.counts.refused, 10_000);
        assert!(rx.take_out().is_empty(), "never answered");
        assert!(rx.refused.len() <= REFUSED_KEPT);
        assert_eq!(t.active_count(), 0);
        // The accepted one still gets in.
        rx.handle(addr(7001), &handshake_from(MAC), now);
        assert_eq!(rx.take_out().len(), 1);
    }

    #[test]
    fn a_tracker_that_reboots_or_moves_keeps_its_node() {
        let t = Table::new();
        let mut rx = joined(&t);
        let slot = t.find_node(NodeAddr::slimevr(MAC, 0));
        let now = Instant::now();
        // Rebooted: a handshake again, numbers from the start.
        rx.handle(addr(5000), &handshake_from(MAC), now);
        rx.handle(addr(5000), &info(1, 0), now);
        rx.handle(
            addr(5000),
            &rotation_and_accel(2, 0, &Rotation::identity(), [0.0; 3]),
            now,
        );
        assert_eq!(
            drain(&t).len(),
            1,
            "numbering starts again with a handshake"
        );
        // Another address (DHCP gave it a new one), same MAC.
        rx.handle(addr(5100), &handshake_from(MAC), now);
        rx.handle(addr(5100), &info(1, 0), now);
        assert_eq!(t.find_node(NodeAddr::slimevr(MAC, 0)), slot);
        assert_eq!(t.active_count(), 1, "no second node");
        assert_eq!(rx.trackers.len(), 1);
        // Silent longer than the stale time: forgotten (its node leaves by detection's rule).
        rx.tick(now + Duration::from_secs(2));
        assert!(rx.trackers.is_empty());
    }
}

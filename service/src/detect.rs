//! Device detection (paper, section 2.2): once a second, probe every address of the scan range
//! and every static node with one query byte from the service's socket (one probe at a time,
//! at most 2 ms apart, so that the answers do not collide on the radio); a node enters the
//! inquiry table when it answers a probe with a valid frame, and leaves it when it has been
//! silent for longer than the stale time. Changes are logged and published as table events.
//!
//! Answers to probes arrive at the query loop (same socket); the loop reports senders it does
//! not know that sent valid frames, and detection accepts only those it probed recently: a
//! stray or spoofed sender is counted by the loop and never added.

use crate::table::{ANSWERED_PROBE, Table, pack, unpack};
use flextrack_app::unix_ns;
use flextrack_ipc::{IpcError, Publishing};
use flextrack_shared::payload::{TableEvent, table_event};
use std::collections::HashMap;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// An IPv4 range `a.b.c.d/len`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Subnet {
    pub base: Ipv4Addr,
    pub prefix: u8,
}

impl std::str::FromStr for Subnet {
    type Err = String;

    fn from_str(s: &str) -> Result<Subnet, String> {
        let (ip, len) = s.split_once('/').unwrap_or((s, "32"));
        let base: Ipv4Addr = ip
            .parse()
            .map_err(|_| format!("{s:?}: {ip:?} is not an IPv4 address"))?;
        let prefix: u8 = len
            .parse()
            .ok()
            .filter(|p| (16..=32).contains(p))
            .ok_or_else(|| format!("{s:?}: the prefix length must be 16..32"))?;
        Ok(Subnet { base, prefix })
    }
}

impl Subnet {
    /// Host addresses of the range (network and broadcast addresses left out for /24 and
    /// larger ranges).
    pub fn hosts(&self) -> Vec<Ipv4Addr> {
        let mask = if self.prefix == 0 {
            0
        } else {
            u32::MAX << (32 - u32::from(self.prefix))
        };
        let net = u32::from(self.base) & mask;
        let size = 1u64 << (32 - u32::from(self.prefix));
        let (first, last) = if size > 2 {
            (1, size - 2)
        } else {
            (0, size - 1)
        };
        (first..=last)
            .map(|k| Ipv4Addr::from(net + k as u32))
            .collect()
    }
}

pub struct DetectConfig {
    pub scan: Vec<Subnet>,
    pub port: u16,
    pub static_nodes: Vec<SocketAddrV4>,
    pub stale_after: Duration,
    pub probe_every: Duration,
    /// Hand probes to the query loop instead of sending them (sequential strategy).
    pub probe_via_loop: bool,
    /// Nodes send unprompted (auto-send, the passive strategy): a sender that also sends
    /// outside probe windows may still join when it answers a probe.
    pub unprompted_ok: bool,
}

/// A probe's answer must come this soon after it (detection looks at answers every 20 ms).
pub const ANSWER_WINDOW: Duration = Duration::from_millis(150);
/// A sender heard outside any probe window is not admitted for this long (it sends
/// unprompted: not a node answering queries).
pub const CHATTER_HOLD: Duration = Duration::from_secs(5);

/// Whether a sender heard now joins: it answered a probe of this sweep within the window, and
/// (unless nodes send unprompted) it was not heard outside a window lately.
fn admits(
    probed_at: Option<Instant>,
    chatter_at: Option<Instant>,
    now: Instant,
    unprompted_ok: bool,
) -> bool {
    let answered = probed_at.is_some_and(|at| now.duration_since(at) <= ANSWER_WINDOW);
    let chatty = chatter_at.is_some_and(|at| now.duration_since(at) < CHATTER_HOLD);
    answered && (unprompted_ok || !chatty)
}

/// Runs detection until `stop` is set.
pub fn run(
    cfg: &DetectConfig,
    socket: &UdpSocket,
    table: &Table,
    events: TableEvents,
    stop: &AtomicBool,
) -> Result<(), IpcError> {
    let mut targets: Vec<SocketAddrV4> = cfg
        .scan
        .iter()
        .flat_map(|s| s.hosts())
        .map(|ip| SocketAddrV4::new(ip, cfg.port))
        .collect();
    for n in &cfg.static_nodes {
        if !targets.contains(n) {
            targets.push(*n);
        }
    }
    tracing::info!(
        "detection: probing {} addresses every {:?}, stale after {:?}",
        targets.len(),
        cfg.probe_every,
        cfg.stale_after
    );
    let mut probed: HashMap<u64, Instant> = HashMap::new();
    let mut chatter: HashMap<u64, Instant> = HashMap::new();
    let mut next_sweep = Instant::now();
    // Probes go out one at a time, `spacing` apart: answers from every node of a sweep at once
    // would collide on a shared radio medium.
    let spacing = (cfg.probe_every / targets.len().max(1) as u32).min(Duration::from_millis(2));
    let mut sweep: Option<(usize, Instant)> = None;
    let mut rejected_unprobed = 0u64;
    let mut last_warn = Instant::now() - Duration::from_secs(60);
    let mut last_housekeeping = Instant::now() - Duration::from_secs(1);
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        if sweep.is_none() && now >= next_sweep {
            next_sweep += cfg.probe_every;
            if next_sweep < now {
                next_sweep = now + cfg.probe_every;
            }
            sweep = Some((0, now));
            probed.retain(|_, at| now.duration_since(*at) <= ANSWER_WINDOW);
            chatter.retain(|_, at| now.duration_since(*at) < CHATTER_HOLD);
        }
        if let Some((k, due)) = sweep
            && now >= due
        {
            let mut k = k;
            // Skip nodes already in the table.
            while k < targets.len() && table.find(targets[k]).is_some() {
                k += 1;
            }
            if k < targets.len() {
                let sent = if cfg.probe_via_loop {
                    table.probes.push(pack(targets[k]))
                } else {
                    socket.send_to(&[0u8], SocketAddr::V4(targets[k])).is_ok()
                };
                if sent {
                    probed.insert(pack(targets[k]), now);
                }
                sweep = Some((k + 1, now + spacing));
            } else {
                sweep = None;
            }
        }
        std::thread::sleep(
            spacing
                .min(Duration::from_millis(20))
                .max(Duration::from_micros(500)),
        );
        if last_housekeeping.elapsed() < Duration::from_millis(20) {
            continue;
        }
        last_housekeeping = Instant::now();
        let now = Instant::now();
        // Answers to probes.
        while let Some(entry) = table.candidates.pop() {
            let c = entry & !ANSWERED_PROBE;
            let addr = unpack(c);
            // One admission per probe: the probe is used up by its answer. Probes the loop
            // sends are matched by the loop (it knows when each went out); those sent here,
            // by their time.
            let probed_at = probed.remove(&c);
            let answered = if cfg.probe_via_loop {
                (entry & ANSWERED_PROBE != 0).then_some(now)
            } else {
                probed_at
            };
            if !admits(answered, chatter.get(&c).copied(), now, cfg.unprompted_ok) {
                let in_window = answered.is_some_and(|at| now.duration_since(at) <= ANSWER_WINDOW);
                if !in_window {
                    chatter.insert(c, now);
                }
                rejected_unprobed += 1;
                continue;
            }
            if table.find(addr).is_some() {
                continue;
            }
            match table.add(addr) {
                Some(slot) => {
                    let size = table.active_count();
                    tracing::info!("node {addr} joined (slot {slot}, {size} in the table)");
                    events.publish(addr.into(), slot as u16, (table_event::ADDED, 0), size);
                }
                None => {
                    if last_warn.elapsed() > Duration::from_secs(10) {
                        tracing::warn!("node {addr} answered but the table is full");
                        last_warn = Instant::now();
                    }
                }
            }
        }
        if rejected_unprobed > 0 && last_warn.elapsed() > Duration::from_secs(10) {
            tracing::warn!(
                "{rejected_unprobed} datagrams with valid frames from senders that did not answer a probe (not added)"
            );
            rejected_unprobed = 0;
            last_warn = Instant::now();
        }
        // Stale nodes.
        let now_ns = table.now_ns();
        let stale_ns = cfg.stale_after.as_nanos() as u64;
        for (slot, s) in table.slots() {
            if !s.is_active() {
                continue;
            }
            let seen = s.last_seen_ns();
            if now_ns.saturating_sub(seen) > stale_ns {
                let addr = s.node_addr();
                table.remove(slot);
                let size = table.active_count();
                tracing::info!(
                    "node {addr} left: silent for more than {:?} ({size} in the table)",
                    cfg.stale_after
                );
                events.publish(addr, slot as u16, (table_event::REMOVED, 0), size);
            }
        }
        events.out.update_connections();
    }
    Ok(())
}

/// The table events' topic, and the calibration in force to say which actor a node is.
pub struct TableEvents {
    pub out: Publishing<TableEvent>,
    pub in_force: crate::control::InForce,
}

impl TableEvents {
    /// One table event (`kind`, `detail`) out, naming the node's actor under the calibration
    /// in force; a failure to publish is logged, never fatal.
    pub(crate) fn publish(
        &self,
        addr: flextrack_shared::payload::NodeAddr,
        slot: u16,
        (kind, detail): (u8, u8),
        size: usize,
    ) {
        let e = TableEvent {
            time_ns: unix_ns(),
            addr,
            table_size: size as u32,
            slot,
            kind,
            detail,
            actor: self.in_force.actor_of(addr),
            ..TableEvent::default()
        };
        if let Err(err) = self.out.send_copy(e) {
            tracing::warn!("publishing a table event: {err}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_an_answer_to_a_probe_admits_and_chatter_keeps_a_sender_out() {
        let t = Instant::now();
        let ms = Duration::from_millis;
        // Answered within the window.
        assert!(admits(Some(t), None, t + ms(3), false));
        // Too late, or never probed.
        assert!(!admits(Some(t), None, t + ms(400), false));
        assert!(!admits(None, None, t, false));
        // Heard outside a window lately: not admitted even when its datagram falls in one.
        assert!(!admits(Some(t), Some(t - ms(500)), t + ms(3), false));
        assert!(admits(
            Some(t),
            Some(t - CHATTER_HOLD - ms(1)),
            t + ms(3),
            false
        ));
        // Auto-sending nodes (passive strategy) may chatter.
        assert!(admits(Some(t), Some(t - ms(10)), t + ms(3), true));
    }

    #[test]
    fn subnets_list_their_hosts() {
        let s: Subnet = "127.0.1.0/24".parse().expect("subnet");
        let h = s.hosts();
        assert_eq!(h.len(), 254);
        assert_eq!(h[0], Ipv4Addr::new(127, 0, 1, 1));
        assert_eq!(h[253], Ipv4Addr::new(127, 0, 1, 254));
        let one: Subnet = "127.0.0.9".parse().expect("host");
        assert_eq!(one.hosts(), vec![Ipv4Addr::new(127, 0, 0, 9)]);
        assert!(
            "127.0.0.0/8".parse::<Subnet>().is_err(),
            "too large to probe every second"
        );
        assert!("nonsense/24".parse::<Subnet>().is_err());
    }
}

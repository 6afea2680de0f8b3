//! The ring strategy (issue 27): nodes with protocol-2 firmware return every sensor cycle the
//! service has not acknowledged.
//!
//! - `host_firmware_every_cycle_once_in_order`: four `flextrack-node-host` nodes (the real
//!   firmware core) behind serial lines with 5% garbage and 10% of datagrams lost both ways:
//!   every cycle published once, in order, no gap, nothing lost for good, the losses made up.
//! - `mixed_table_silence_and_reboot`: two protocol-1 nodes among protocol-2 ones, each at its
//!   best; a node out of range for longer than its ring holds: exactly the overwritten cycles
//!   counted lost; a node switched off and on: re-synchronised, no cycle twice, no false loss.
//! - `forged_replies_are_refused_and_skip_nothing`: a node whose replies are now and then far
//!   ahead, inflated or truncated: each refused and counted, every real cycle still delivered.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use flextrack_ipc::Ipc;
use flextrack_service::Strategy;
use flextrack_shared::payload::{NodeAddr, NodeSample, Statistics, sample_flags};
use flextrack_shared::wire::{self, Frame, FrameType, ring};
use flextrack_tests::{InProcessService, Rig, eventually, unique};
use std::collections::{HashMap, HashSet};
use std::net::{SocketAddrV4, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

const FRAMES: [FrameType; 3] = [
    FrameType::Time,
    FrameType::Acceleration,
    FrameType::Quaternion,
];

/// Every sample published for `seconds` once `until` says the table is ready.
fn collect(ipc: &Ipc, seconds: f64) -> Vec<NodeSample> {
    let sub = ipc.node_samples_subscriber().unwrap();
    let mut out = Vec::new();
    let mut batches = Vec::new();
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    while Instant::now() < end {
        batches.clear();
        sub.receive_all(Duration::from_millis(20), &mut batches)
            .unwrap();
        out.extend(batches.iter().flat_map(|b| b.as_slice().iter().copied()));
    }
    out
}

fn latest_stats(ipc: &Ipc) -> Statistics {
    let stats = ipc.statistics_subscriber().unwrap();
    eventually(Duration::from_secs(5), || {
        let mut s = Vec::new();
        stats
            .receive_all(Duration::from_millis(300), &mut s)
            .unwrap();
        s.last().copied()
    })
    .expect("statistics")
}

fn wait_for_nodes(ipc: &Ipc, n: usize, protocol2: usize) {
    let stats = ipc.statistics_subscriber().unwrap();
    eventually(Duration::from_secs(20), || {
        let mut s = Vec::new();
        stats
            .receive_all(Duration::from_millis(200), &mut s)
            .unwrap();
        s.last()
            .filter(|s| {
                s.count as usize == n
                    && s.nodes().iter().filter(|x| x.protocol == 2).count() == protocol2
            })
            .map(|_| ())
    })
    .expect("every node joined, with its protocol known");
}

/// Per node: the cycle counters in publishing order.
fn cycles_by_node(samples: &[NodeSample]) -> HashMap<NodeAddr, Vec<u32>> {
    let mut m: HashMap<NodeAddr, Vec<u32>> = HashMap::new();
    for s in samples {
        m.entry(s.addr).or_default().push(s.cycle);
    }
    m
}

/// Strictly increasing by one: every cycle once, in order, no gap.
fn contiguous(c: &[u32]) -> bool {
    c.windows(2).all(|w| w[1] == w[0] + 1)
}

#[test]
fn host_firmware_every_cycle_once_in_order() {
    const NODES: usize = 4;
    let u = unique("ring-fw");
    let dir = std::env::temp_dir().join(format!("ft-ring-{}-{}", std::process::id(), u.port));
    let _ = std::fs::remove_dir_all(&dir);
    let emu = flextrack_sim::Emulator::start(&flextrack_sim::SimConfig {
        uart_out: Some(dir.clone()),
        uart_garbage: 0.05,
        frames: FRAMES.to_vec(),
        seed: Some(27),
        ..u.sim(NODES)
    })
    .unwrap();
    let hosts = crate::firmware::host_nodes(&emu, &["--drop-percent", "10"]);
    let mut cfg = u.service();
    cfg.strategy = Strategy::Ring;
    let _svc = InProcessService::start(cfg);
    let ipc = Ipc::new(&u.topics, "test").unwrap();
    wait_for_nodes(&ipc, NODES, NODES);
    let before = latest_stats(&ipc);
    let samples = collect(&ipc, 6.0);
    let after = latest_stats(&ipc);
    let by = cycles_by_node(&samples);
    assert_eq!(by.len(), NODES, "every node published");
    let index: HashMap<NodeAddr, usize> = emu
        .nodes
        .iter()
        .enumerate()
        .map(|(k, n)| (NodeAddr::from(n.spec.addr), k))
        .collect();
    for s in &samples {
        assert!(
            s.cycle > 0,
            "a protocol-2 node's sample carries its counter"
        );
        assert!(!s.has(sample_flags::REPEAT), "nothing is published twice");
        let raw = s.quat_wxyz.map(|c| wire::to_fixed(c, 1.0));
        let k = index[&s.addr];
        assert!(emu.uart_links[k].sent(raw), "published but never sent");
        assert!(s.sample_time_ns <= s.receive_time_ns);
    }
    let total = |s: &Statistics, f: fn(&flextrack_shared::payload::NodeStats) -> u64| {
        s.nodes().iter().map(f).sum::<u64>()
    };
    eprintln!(
        "host firmware, 5% serial garbage, 10% datagrams lost each way: cycles per node {:?} in 6 s; recovered {}, lost {}, duplicates dropped {}; garbage bursts on the lines {:?}",
        by.values().map(Vec::len).collect::<Vec<_>>(),
        total(&after, |n| n.cycles_recovered) - total(&before, |n| n.cycles_recovered),
        total(&after, |n| n.cycles_lost) - total(&before, |n| n.cycles_lost),
        total(&after, |n| n.duplicates) - total(&before, |n| n.duplicates),
        emu.uart_links
            .iter()
            .map(|l| l.counters.garbage.load(Ordering::Relaxed))
            .collect::<Vec<_>>()
    );
    for (addr, c) in &by {
        assert!(
            contiguous(c),
            "{addr}: every cycle once, in order: {} cycles, first {:?}, gaps {:?}",
            c.len(),
            c.first(),
            c.windows(2)
                .filter(|w| w[1] != w[0] + 1)
                .take(5)
                .collect::<Vec<_>>()
        );
        // 6 s at 200 Hz, less what the serial line's garbage cost.
        assert!(c.len() > 1000, "{addr}: {} cycles in 6 s", c.len());
    }
    assert_eq!(
        total(&after, |n| n.cycles_lost),
        total(&before, |n| n.cycles_lost),
        "nothing lost for good"
    );
    assert!(
        total(&after, |n| n.cycles_recovered) > total(&before, |n| n.cycles_recovered),
        "the datagrams lost were made up by the ring"
    );
    drop(hosts);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn mixed_table_silence_and_reboot() {
    const NODES: usize = 6;
    // Nodes 5 and 6 run protocol-1 firmware.
    let rig = Rig::start_with(
        "ring-mixed",
        NODES,
        |c| {
            c.frames = FRAMES.to_vec();
            c.legacy_nodes = 2;
            c.seed = Some(2727);
        },
        |s| s.strategy = Strategy::Ring,
    );
    let ipc = Ipc::new(&rig.unique.topics, "test").unwrap();
    wait_for_nodes(&ipc, NODES, NODES - 2);
    let addr = |k: usize| NodeAddr::from(rig.emulator.nodes[k].spec.addr);
    let before = latest_stats(&ipc);
    // A second into the window, node 2 goes out of range for 500 ms (100 cycles at 200 Hz;
    // its ring holds 32), its sensor running; at two seconds node 3 is switched off for
    // 300 ms and boots again (a new boot id, its counter from 1).
    let (silent, rebooted_node) = (rig.emulator.nodes[1].clone(), rig.emulator.nodes[2].clone());
    let events = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_secs(1));
        let t = silent.now();
        silent
            .muted_until_ms
            .store(((t + 0.5) * 1000.0) as u64, Ordering::Relaxed);
        std::thread::sleep(Duration::from_secs(1));
        let t = rebooted_node.now();
        rebooted_node
            .muted_until_ms
            .store(((t + 0.3) * 1000.0) as u64, Ordering::Relaxed);
        // It boots again while still out of range: the first the service hears of it is
        // the new boot.
        std::thread::sleep(Duration::from_millis(200));
        rebooted_node.reboot(rebooted_node.now());
    });
    let samples = collect(&ipc, 4.0);
    let after = latest_stats(&ipc);
    events.join().unwrap();
    let by = cycles_by_node(&samples);

    // The protocol-1 nodes: latest cycles as before (no counter), at a good rate.
    for k in [4, 5] {
        let n = samples.iter().filter(|s| s.addr == addr(k)).count();
        assert!(
            samples
                .iter()
                .filter(|s| s.addr == addr(k))
                .all(|s| s.cycle == 0)
        );
        let fresh = samples
            .iter()
            .filter(|s| s.addr == addr(k) && !s.has(sample_flags::REPEAT))
            .count();
        assert!(
            fresh > 400,
            "protocol-1 node {k}: {fresh} fresh of {n} in 4 s"
        );
        let st = after.nodes().iter().find(|x| x.addr == addr(k)).unwrap();
        assert_eq!(st.protocol, 1);
    }
    // The protocol-2 nodes that were never silent: every cycle, once, in order.
    for k in [0, 3] {
        let c = &by[&addr(k)];
        assert!(
            contiguous(c),
            "node {k}: {:?}",
            c.windows(2)
                .filter(|w| w[1] != w[0] + 1)
                .take(5)
                .collect::<Vec<_>>()
        );
        assert!(c.len() > 600, "node {k}: {} cycles in 4 s", c.len());
    }
    // The silent node: one gap, exactly what the service counted lost, about the 100 cycles
    // of the silence less the 32 the ring kept.
    let c = &by[&addr(1)];
    let gaps: Vec<u32> = c
        .windows(2)
        .filter(|w| w[1] != w[0] + 1)
        .map(|w| {
            assert!(w[1] > w[0], "in order");
            w[1] - w[0] - 1
        })
        .collect();
    let st = |s: &Statistics| *s.nodes().iter().find(|x| x.addr == addr(1)).unwrap();
    assert!(rig.emulator.nodes[1].counters.muted.load(Ordering::Relaxed) > 0);
    let counted = st(&after).cycles_lost - st(&before).cycles_lost;
    assert_eq!(gaps.len(), 1, "one gap: {gaps:?}");
    assert_eq!(
        u64::from(gaps[0]),
        counted,
        "exactly the overwritten cycles"
    );
    assert!(
        (50..=90).contains(&gaps[0]),
        "{} lost of a 500 ms silence",
        gaps[0]
    );
    assert!(st(&after).cycles_recovered > st(&before).cycles_recovered);

    // The node switched off and on: its counter starts again; re-synchronised with no cycle
    // published twice and no false loss.
    let rebooted = addr(2);
    let mut quats = HashSet::new();
    for s in samples.iter().filter(|s| s.addr == rebooted) {
        assert!(
            quats.insert(s.quat_wxyz.map(f32::to_bits)),
            "a cycle published twice"
        );
    }
    let c = &by[&rebooted];
    let restarts: Vec<usize> = c
        .windows(2)
        .enumerate()
        .filter(|(_, w)| w[1] <= w[0])
        .map(|(i, _)| i + 1)
        .collect();
    let around: Vec<&[u32]> = restarts
        .iter()
        .map(|&r| &c[r.saturating_sub(3)..(r + 3).min(c.len())])
        .collect();
    assert_eq!(restarts.len(), 1, "one restart of the counter: {around:?}");
    let split = restarts[0];
    assert!(
        c[split] <= 40,
        "from its first cycles after the boot: {}",
        c[split]
    );
    assert!(contiguous(&c[..split]) && contiguous(&c[split..]));
    assert_eq!(
        st_of(&after, rebooted).cycles_lost,
        st_of(&before, rebooted).cycles_lost,
        "a reboot is not a loss"
    );
}

fn st_of(s: &Statistics, a: NodeAddr) -> flextrack_shared::payload::NodeStats {
    *s.nodes().iter().find(|x| x.addr == a).unwrap()
}

/// A protocol-2 node written from the protocol, whose replies are now and then forged: far
/// ahead, inflated (a count larger than the datagram holds) or truncated.
fn forging_node(addr: SocketAddrV4, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<u64> {
    let sock = UdpSocket::bind(addr).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    std::thread::spawn(move || {
        let start = Instant::now();
        let boot = 0x5151u16;
        let cycle_bytes = |k: u32| -> Vec<u8> {
            let a = (k % 1000) as f32 / 1000.0;
            let q = [(1.0 - a * a).sqrt(), a, 0.0, 0.0];
            Frame::quaternion_wxyz(q).encode().to_vec()
        };
        let mut buf = [0u8; 2048];
        let mut out = Vec::new();
        let mut replies = 0u64;
        let mut forged = 0u64;
        while !stop.load(Ordering::Relaxed) {
            let Ok((n, from)) = sock.recv_from(&mut buf) else {
                continue;
            };
            let newest = (start.elapsed().as_secs_f64() * 200.0) as u32 + 1;
            if buf[..n].starts_with(&[0xFF, 0xAA]) {
                // A JY901 command (the service's register reads): as the firmware, no answer
                // of its own, and this node has no sensor to answer it.
                continue;
            }
            let Some(ack) = ring::decode_query(&buf[..n]) else {
                // A probe: the latest cycle, as any node answers it.
                let _ = sock.send_to(&cycle_bytes(newest), from);
                continue;
            };
            let oldest = newest.saturating_sub(ring::RING_CYCLES - 1).max(1);
            let first = match ack {
                Some(a) if a.boot == boot && a.counter + 1 >= oldest && a.counter <= newest => {
                    a.counter + 1
                }
                _ => oldest,
            };
            let cycles: Vec<Vec<u8>> = (first..=newest).map(cycle_bytes).collect();
            let header = ring::ReplyHeader {
                boot,
                first,
                newest,
                now_ms: start.elapsed().as_millis() as u32,
                ..ring::ReplyHeader::default()
            };
            ring::encode_reply(header, cycles.iter().map(|c| (1u32, &c[..])), &mut out);
            replies += 1;
            match replies % 10 {
                3 => {
                    // Far ahead: a million cycles the sensor could not have counted.
                    let far = newest + 1_000_000;
                    out[6..10].copy_from_slice(&far.to_le_bytes());
                    let newest_forged = far + u32::from(out[3]);
                    out[10..14].copy_from_slice(&newest_forged.to_le_bytes());
                    forged += 1;
                }
                6 => {
                    out[3] = out[3].saturating_add(5);
                    forged += 1;
                }
                9 if out.len() > ring::HEADER_LEN + 5 => {
                    out.truncate(out.len() - 5);
                    forged += 1;
                }
                _ => {}
            }
            let _ = sock.send_to(&out, from);
        }
        forged
    })
}

#[test]
fn forged_replies_are_refused_and_skip_nothing() {
    let u = unique("ring-forged");
    let o = u.base.octets();
    let addr = SocketAddrV4::new(std::net::Ipv4Addr::new(o[0], o[1], o[2], 60), u.port);
    let stop = Arc::new(AtomicBool::new(false));
    let node = forging_node(addr, stop.clone());
    let mut cfg = u.service();
    cfg.strategy = Strategy::Ring;
    cfg.static_nodes = vec![addr];
    let _svc = InProcessService::start(cfg);
    let ipc = Ipc::new(&u.topics, "test").unwrap();
    wait_for_nodes(&ipc, 1, 1);
    // Counted over the window the cycles are collected in: what a loaded machine may lose
    // while the node joins (its ring outrun before the first query) is not the forger's doing.
    let before = st_of(&latest_stats(&ipc), NodeAddr::from(addr));
    let samples = collect(&ipc, 3.0);
    let after = latest_stats(&ipc);
    stop.store(true, Ordering::Relaxed);
    let forged = node.join().unwrap();
    let c = &cycles_by_node(&samples)[&NodeAddr::from(addr)];
    assert!(contiguous(c), "every real cycle, once, in order");
    assert!(c.len() > 500, "{} cycles in 3 s", c.len());
    let st = st_of(&after, NodeAddr::from(addr));
    assert!(forged > 30, "{forged} forged replies sent");
    assert!(st.ring_refused > 20, "{} refused", st.ring_refused);
    assert_eq!(
        st.cycles_lost - before.cycles_lost,
        0,
        "a forged counter did not make the service skip"
    );
}

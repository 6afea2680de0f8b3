//! The host build of the node firmware as the nodes (issue 12): the emulator's sensors write
//! their serial byte streams into FIFOs (`--uart-out`), one `flextrack-node-host` per node
//! assembles the frames and answers the service's queries over UDP, exactly as the ESP-12S
//! sketch does over the same core.
//!
//! - `host_firmware_nodes_serve_the_service`: every node found; every published quaternion is
//!   one the sensor sent, although the serial lines carry garbage, truncated frames and bad
//!   checksums; repeats are flagged; the sensor's rate is read back through the firmware (a
//!   register read forwarded to the UART and its 0x5F reply returned).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use flextrack_ipc::Ipc;
use flextrack_shared::payload::{NodeAddr, sample_flags};
use flextrack_shared::wire::{FrameType, to_fixed};
use flextrack_tests::{ChildGuard, InProcessService, unique};
use std::collections::HashMap;
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

pub(crate) fn node_host() -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../firmware/host/build/flextrack-node-host");
    assert!(
        p.exists(),
        "{} is missing: build it with `make -C firmware/host` (scripts/test.sh does)",
        p.display()
    );
    p
}

/// One `flextrack-node-host` per node of an emulator started with `--uart-out`: each reads its
/// node's serial line and serves the node's address (killed when the guards drop).
pub(crate) fn host_nodes(emu: &flextrack_sim::Emulator, extra: &[&str]) -> Vec<ChildGuard> {
    emu.nodes
        .iter()
        .zip(&emu.uart_links)
        .map(|(n, link)| {
            ChildGuard::spawn(
                Command::new(node_host())
                    .arg("--uart")
                    .arg(&link.tx_path)
                    .arg("--uart-out")
                    .arg(&link.rx_path)
                    .arg("--listen")
                    .arg(n.spec.addr.to_string())
                    .args(extra)
                    .arg("--quiet"),
            )
        })
        .collect()
}

#[test]
fn host_firmware_nodes_serve_the_service() {
    const NODES: usize = 4;
    let u = unique("firmware");
    let dir = std::env::temp_dir().join(format!("ft-uart-{}-{}", std::process::id(), u.port));
    let _ = std::fs::remove_dir_all(&dir);
    let emu = flextrack_sim::Emulator::start(&flextrack_sim::SimConfig {
        uart_out: Some(dir.clone()),
        uart_garbage: 0.05,
        frames: vec![FrameType::Time, FrameType::Quaternion],
        seed: Some(12),
        ..u.sim(NODES)
    })
    .unwrap();
    let mut hosts = host_nodes(&emu, &[]);
    let _svc = InProcessService::start(u.service());
    let ipc = Ipc::new(&u.topics, "test").unwrap();
    let sub = ipc.node_samples_subscriber().unwrap();
    let stats = ipc.statistics_subscriber().unwrap();
    let index: HashMap<NodeAddr, usize> = emu
        .nodes
        .iter()
        .enumerate()
        .map(|(k, n)| (NodeAddr::from(n.spec.addr), k))
        .collect();

    let mut per = vec![(0u64, 0u64); NODES];
    let mut not_sent = Vec::new();
    let end = Instant::now() + Duration::from_secs(12);
    let mut batches = Vec::new();
    let mut first: Option<Instant> = None;
    while Instant::now() < end && per.iter().any(|p| p.1 < 300) {
        batches.clear();
        sub.receive_all(Duration::from_millis(20), &mut batches)
            .unwrap();
        for s in batches.iter().flat_map(|b| b.as_slice()) {
            first.get_or_insert_with(Instant::now);
            let k = *index.get(&s.addr).expect("only the nodes publish");
            per[k].0 += 1;
            if !s.has(sample_flags::REPEAT) {
                per[k].1 += 1;
            }
            assert!(s.has(sample_flags::HAS_QUATERNION | sample_flags::HAS_TIME));
            let raw = s.quat_wxyz.map(|c| to_fixed(c, 1.0));
            if !emu.uart_links[k].sent(raw) {
                not_sent.push((s.addr, s.quat_wxyz));
            }
        }
    }
    let secs = first.map_or(0.0, |t| t.elapsed().as_secs_f64());
    eprintln!(
        "samples (all, fresh) per node: {per:?} in {secs:.2} s: fresh {:.1} Hz per node (sensor 200 Hz)",
        per.iter().map(|p| p.1 as f64).sum::<f64>() / NODES as f64 / secs.max(1e-9)
    );
    assert!(
        per.iter().all(|p| p.1 >= 300),
        "every node delivers fresh samples: {per:?}"
    );
    assert!(
        not_sent.is_empty(),
        "published but never sent: {not_sent:?}"
    );
    for l in &emu.uart_links {
        assert!(
            l.counters
                .garbage
                .load(std::sync::atomic::Ordering::Relaxed)
                > 0,
            "the test injected garbage"
        );
    }
    // The sensor's rate, read back through the firmware.
    let known = (0..30).any(|_| {
        let mut s = Vec::new();
        stats
            .receive_all(Duration::from_millis(200), &mut s)
            .unwrap();
        s.last().is_some_and(|s| {
            s.count as usize == NODES && s.nodes().iter().all(|n| (n.sensor_hz - 200.0).abs() < 0.5)
        })
    });
    assert!(known, "the service read RRATE = 200 Hz from every node");

    // flextrack-nodes config: through the service, the firmware and the UART to the sensor,
    // confirmed by reading the registers back.
    let settings = flextrack_nodes::Settings {
        rate_hz: Some(100.0),
        frames: Some(vec![FrameType::Time, FrameType::Quaternion]),
        baud: Some(115_200),
        save: true,
    };
    let cmd = flextrack_nodes::config_command(None, &settings).unwrap();
    let r = flextrack_nodes::send(&u.topics, &cmd).unwrap();
    eprint!("{}", flextrack_nodes::describe(&r));
    flextrack_nodes::check(&r).unwrap();
    assert_eq!(r.results().len(), NODES);
    for n in &emu.nodes {
        assert_eq!(
            n.register(flextrack_shared::wire::reg::RRATE),
            0x09,
            "100 Hz reached the sensor"
        );
    }
    // The loop reads the new rate and paces the nodes by it.
    let paced = (0..30).any(|_| {
        let mut s = Vec::new();
        stats
            .receive_all(Duration::from_millis(200), &mut s)
            .unwrap();
        s.last()
            .is_some_and(|s| s.nodes().iter().all(|n| (n.sensor_hz - 100.0).abs() < 0.5))
    });
    assert!(paced, "the service learned the new rate");
    // A setting the UART cannot carry is refused before anything is written.
    let too_much = flextrack_nodes::Settings {
        rate_hz: Some(200.0),
        frames: Some(vec![
            FrameType::Acceleration,
            FrameType::AngularVelocity,
            FrameType::Angle,
            FrameType::Quaternion,
        ]),
        baud: Some(9600),
        save: false,
    };
    let e = flextrack_nodes::config_command(None, &too_much).unwrap_err();
    assert!(e.to_string().contains("9600"), "{e}");
    // The service refuses it too when only part is given (it reads the rest from the node).
    let partial = flextrack_nodes::Settings {
        rate_hz: None,
        baud: Some(9600),
        ..too_much
    };
    let cmd = flextrack_nodes::config_command(None, &partial).unwrap();
    let r = flextrack_nodes::send(&u.topics, &cmd).unwrap();
    assert!(
        r.results()
            .iter()
            .all(|n| n.ok == 0 && n.reason().contains("nothing written"))
    );
    for n in &emu.nodes {
        assert_eq!(
            n.register(flextrack_shared::wire::reg::BAUD),
            6,
            "nothing was written"
        );
    }
    // An unknown address is named.
    let cmd = flextrack_nodes::config_command(
        Some(NodeAddr::from(
            "127.0.0.9:1".parse::<std::net::SocketAddrV4>().unwrap(),
        )),
        &settings,
    )
    .unwrap();
    let e = flextrack_nodes::send(&u.topics, &cmd)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("127.0.0.9:1") && e.contains("not in the table"),
        "{e}"
    );
    // A node that stops answering is named with the reason; the others confirm.
    drop(hosts.remove(0));
    let cmd = flextrack_nodes::config_command(None, &settings).unwrap();
    let r = flextrack_nodes::send(&u.topics, &cmd).unwrap();
    eprint!("{}", flextrack_nodes::describe(&r));
    let dead = NodeAddr::from(emu.nodes[0].spec.addr);
    for n in r.results() {
        if n.addr == dead {
            assert_eq!(n.ok, 0);
            assert!(n.reason().contains("no answer"), "{}", n.reason());
        } else {
            assert_eq!(n.ok, 1, "{}", n.reason());
        }
    }
    drop(hosts);
    emu.stop();
    let _ = std::fs::remove_dir_all(&dir);
}

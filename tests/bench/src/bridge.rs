//! `flextrack-bench bridge`: two prefixes on this machine stand for two hosts, joined by
//! `flextrack-bridge export` and `import` processes over loopback TCP. Equality of what both
//! sides see, added latency, CPU per 1,000 node samples, recovery after `kill -9`.

use crate::{cpu_ticks, now_ns, pct};
use anyhow::Context;
use flextrack_bridge::WireValue;
use flextrack_ipc::Ipc;
use flextrack_shared::payload::Topics;
use flextrack_tests::{ChildGuard, InProcessService, bin, unique};
use serde_json::json;
use std::collections::HashMap;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// What one side saw: per batch (frame) number, arrival time and the bytes.
#[derive(Default)]
struct Seen {
    batches: HashMap<u64, (u64, Vec<u8>)>,
    frames: HashMap<u64, (u64, Vec<u8>)>,
    samples: u64,
}

fn watch(topics: Topics, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<anyhow::Result<Seen>> {
    std::thread::spawn(move || {
        let ipc = Ipc::new(&topics, "bench-watch")?;
        let s = ipc.node_samples_subscriber()?;
        let k = ipc.skeleton_subscriber()?;
        let mut seen = Seen::default();
        while !stop.load(Ordering::Relaxed) {
            s.wait(Duration::from_millis(5));
            while let Some(b) = s.try_receive()? {
                seen.samples += u64::from(b.count);
                seen.batches
                    .insert(b.batch, (now_ns(), b.wire_bytes().to_vec()));
            }
            while let Some(f) = k.try_receive()? {
                seen.frames
                    .insert(f.frame, (now_ns(), bytemuck::bytes_of(&f).to_vec()));
            }
        }
        Ok(seen)
    })
}

fn spawn_export(near: &Topics, ep: &str) -> ChildGuard {
    ChildGuard::spawn(
        Command::new(bin("flextrack-bridge"))
            .args(["export", "--topics", near.prefix(), "--listen", ep])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )
}

fn spawn_import(
    near: &Topics,
    far: &Topics,
    ep: &str,
    log: Option<&std::path::Path>,
) -> ChildGuard {
    let err = match log.map(std::fs::File::create) {
        Some(Ok(f)) => Stdio::from(f),
        _ => Stdio::null(),
    };
    ChildGuard::spawn(
        Command::new(bin("flextrack-bridge"))
            .args(["import", "--connect", ep])
            .args(["--remote-topics", near.prefix(), "--topics", far.prefix()])
            .stdout(Stdio::null())
            .stderr(err),
    )
}

/// Seconds from now until the far side receives a node-sample batch.
fn time_to_stream(far: &Ipc, timeout: Duration) -> anyhow::Result<Option<f64>> {
    let sub = far.node_samples_subscriber()?;
    while sub.try_receive()?.is_some() {}
    let t = Instant::now();
    while t.elapsed() < timeout {
        sub.wait(Duration::from_millis(2));
        if sub.try_receive()?.is_some() {
            return Ok(Some(t.elapsed().as_secs_f64()));
        }
    }
    Ok(None)
}

pub fn bridge(nodes: usize, seconds: f64, kills: usize) -> anyhow::Result<serde_json::Value> {
    let u = unique("bench-bridge");
    let near = u.topics.clone();
    let far = Topics::new(&format!("{}-far", near.prefix()));
    let ep = format!("tcp/{}", u.service_addr);
    let emu = flextrack_sim::Emulator::start(&u.sim(nodes))?;
    let svc = InProcessService::start(u.service());
    let ipc = Ipc::new(&near, "bench")?;
    std::thread::sleep(Duration::from_millis(1500));
    ipc.send_calibration(
        &emu.truth.calibration().to_request(),
        Duration::from_secs(2),
    )?
    .answered()
    .context("the service did not answer the calibration")?;
    let exporter = spawn_export(&near, &ep);
    let log = std::env::temp_dir().join(format!("ft-bench-bridge-{}.log", std::process::id()));
    let importer = spawn_import(&near, &far, &ep, Some(&log));
    let far_ipc = Ipc::new(&far, "bench-far")?;
    time_to_stream(&far_ipc, Duration::from_secs(15))?
        .context("the far side never received node samples")?;

    println!(
        "bridge: {nodes} nodes (sensors 200 Hz, adaptive), export -> import over loopback TCP, {seconds:.0} s"
    );
    let stop = Arc::new(AtomicBool::new(false));
    let (wn, wf) = (
        watch(near.clone(), stop.clone()),
        watch(far.clone(), stop.clone()),
    );
    std::thread::sleep(Duration::from_millis(300));
    let (e0, i0) = (
        cpu_ticks(exporter.pid()).unwrap_or(0),
        cpu_ticks(importer.pid()).unwrap_or(0),
    );
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let (e1, i1) = (
        cpu_ticks(exporter.pid()).unwrap_or(0),
        cpu_ticks(importer.pid()).unwrap_or(0),
    );
    // Let what is in flight arrive, then stop both watchers.
    std::thread::sleep(Duration::from_millis(300));
    stop.store(true, Ordering::Relaxed);
    let near_seen = wn
        .join()
        .map_err(|_| anyhow::anyhow!("watcher panicked"))??;
    let far_seen = wf
        .join()
        .map_err(|_| anyhow::anyhow!("watcher panicked"))??;

    // Compare over the far side's window.
    let compare = |n: &HashMap<u64, (u64, Vec<u8>)>, f: &HashMap<u64, (u64, Vec<u8>)>| {
        let lo = f.keys().min().copied().unwrap_or(0);
        let hi = f.keys().max().copied().unwrap_or(0);
        let (mut equal, mut differ, mut missing) = (0u64, 0u64, 0u64);
        let mut added = Vec::new();
        for (k, (tn, bn)) in n {
            if !(lo..=hi).contains(k) {
                continue;
            }
            match f.get(k) {
                Some((tf, bf)) if bf == bn => {
                    equal += 1;
                    added.push(tf.saturating_sub(*tn) as f64 / 1e3);
                }
                Some(_) => differ += 1,
                None => missing += 1,
            }
        }
        added.sort_by(f64::total_cmp);
        (equal, differ, missing, added)
    };
    let (be, bd, bm, bl) = compare(&near_seen.batches, &far_seen.batches);
    let (fe, fd, fm, fl) = compare(&near_seen.frames, &far_seen.frames);
    println!(
        "{:<14} {:>9} {:>7} {:>8} {:>13} {:>13}",
        "topic", "equal", "differ", "missing", "added_p50_us", "added_p99_us"
    );
    let mut rows = Vec::new();
    for (name, e, d, m, l) in [
        ("node samples", be, bd, bm, &bl),
        ("skeleton", fe, fd, fm, &fl),
    ] {
        let (p50, p99) = (pct(l, 0.5), pct(l, 0.99));
        println!("{name:<14} {e:>9} {d:>7} {m:>8} {p50:>13.0} {p99:>13.0}");
        rows.push(json!({"topic": name, "equal": e, "differ": d, "missing": m,
            "added_p50_us": p50, "added_p99_us": p99}));
    }
    let hz = 100.0; // USER_HZ of /proc/<pid>/stat
    let carried = far_seen.samples.max(1) as f64;
    let e_ms = (e1 - e0) as f64 / hz * 1e3 / (carried / 1000.0);
    let i_ms = (i1 - i0) as f64 / hz * 1e3 / (carried / 1000.0);
    println!(
        "CPU per 1,000 node samples: export {e_ms:.1} ms, import {i_ms:.1} ms ({:.0} samples/s carried; USER_HZ 100 ticks)",
        carried / (seconds + 0.6)
    );

    // Recovery after kill -9 of either side.
    println!(
        "{:<22} {:>18} {:>12}",
        "kill -9, restart at once", "resumed_after_s", "gap reported"
    );
    let mut recovery = Vec::new();
    let mut exporter = exporter;
    let mut importer = importer;
    for k in 0..kills {
        // An exporter restart is seen by the importer (a new epoch, per-node sequence gaps);
        // after an importer restart the far side's clients count the gap themselves.
        let side = if k % 2 == 0 { "exporter" } else { "importer" };
        let log_k =
            std::env::temp_dir().join(format!("ft-bench-bridge-{}-{k}.log", std::process::id()));
        if side == "exporter" {
            exporter.signal("KILL");
            let _ = exporter.wait_timeout(Duration::from_secs(5));
            exporter = spawn_export(&near, &ep);
        } else {
            importer.signal("KILL");
            let _ = importer.wait_timeout(Duration::from_secs(5));
            importer = spawn_import(&near, &far, &ep, Some(&log_k));
        }
        let resumed = time_to_stream(&far_ipc, Duration::from_secs(10))?;
        std::thread::sleep(Duration::from_millis(300));
        let reported = if side == "exporter" {
            let text = std::fs::read_to_string(&log).unwrap_or_default();
            let n = text.matches("the exporter restarted").count();
            if n > k / 2 { "yes" } else { "no" }
        } else {
            "by clients"
        };
        println!(
            "{side:<22} {:>18} {:>12}",
            resumed.map_or("never".into(), |s| format!("{s:.2}")),
            reported
        );
        recovery.push(json!({"killed": side, "resumed_after_s": resumed, "reported": reported}));
        let _ = std::fs::remove_file(&log_k);
    }
    let _ = std::fs::remove_file(&log);
    drop(exporter);
    drop(importer);
    drop(svc);
    emu.stop();
    Ok(
        json!({"bridge": {"nodes": nodes, "seconds": seconds, "topics": rows,
        "cpu_ms_per_1000_samples": {"export": e_ms, "import": i_ms},
        "recovery": recovery}}),
    )
}

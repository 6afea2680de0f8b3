//! `flextrack-bench loop`: the query loop's period jitter and the service's CPU per sample, idle
//! and with a stopped subscriber.

use super::*;
use flextrack_ipc::Ipc;
use flextrack_tests::{ChildGuard, bin, unique};
use serde_json::json;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

pub(crate) fn loop_bench(nodes: usize, seconds: f64) -> anyhow::Result<serde_json::Value> {
    println!("query loop (round-robin, 1 ms), service as its own process, {nodes} nodes");
    println!(
        "{:<28} {:>8} {:>8} {:>8} {:>14} {:>10}",
        "condition", "p50_us", "p99_us", "max_us", "cpu_us/sample", "samples/s"
    );
    let u = unique("bench-loop");
    let emu = flextrack_sim::Emulator::start(&u.sim(nodes))?;
    let svc = ChildGuard::spawn(
        Command::new(bin("flextrack-service"))
            .args(u.service_args())
            .args(["--strategy", "round-robin"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let ipc = Ipc::new(&u.topics, "bench")?;
    let stats = ipc.statistics_subscriber()?;
    std::thread::sleep(Duration::from_millis(2000));
    let hz = 100.0; // USER_HZ of /proc/<pid>/stat
    let mut rows = Vec::new();
    let mut measure = |label: &str| -> anyhow::Result<()> {
        while stats.try_receive()?.is_some() {}
        let t0 = cpu_ticks(svc.pid()).unwrap_or(0);
        let mut got = Vec::new();
        let start = Instant::now();
        while start.elapsed().as_secs_f64() < seconds {
            stats.receive_all(Duration::from_millis(100), &mut got)?;
        }
        let t1 = cpu_ticks(svc.pid()).unwrap_or(0);
        let n = got.len().max(1) as f64;
        let p50 = got
            .iter()
            .map(|s| f64::from(s.loop_period_p50_us))
            .sum::<f64>()
            / n;
        let p99 = got
            .iter()
            .map(|s| f64::from(s.loop_period_p99_us))
            .fold(0.0, f64::max);
        let max = got
            .iter()
            .map(|s| f64::from(s.loop_period_max_us))
            .fold(0.0, f64::max);
        let rate = got
            .iter()
            .map(|s| s.nodes().iter().map(|x| f64::from(x.rate_hz)).sum::<f64>())
            .sum::<f64>()
            / n;
        let cpu_us = (t1 - t0) as f64 / hz * 1e6;
        let per_sample = cpu_us / (rate * start.elapsed().as_secs_f64()).max(1.0);
        println!("{label:<28} {p50:>8.0} {p99:>8.0} {max:>8.0} {per_sample:>14.2} {rate:>10.0}");
        rows.push(
            json!({"condition": label, "p50_us": p50, "p99_us": p99, "max_us": max,
                         "cpu_us_per_sample": per_sample, "samples_per_s": rate}),
        );
        Ok(())
    };
    measure("no other subscriber")?;
    let dump = ChildGuard::spawn(
        Command::new(bin("flextrack-dump"))
            .args(["nodes", "--topics", u.topics.prefix()])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    std::thread::sleep(Duration::from_millis(500));
    measure("dump subscriber running")?;
    dump.signal("STOP");
    measure("dump subscriber SIGSTOPped")?;
    dump.signal("CONT");
    drop(dump);
    drop(svc);
    emu.stop();
    Ok(json!({"loop": rows}))
}

//! `flextrack-bench latency`: node reply received -> sample and skeleton frame visible to a
//! subscriber.

use super::*;
use anyhow::Context;
use flextrack_ipc::Ipc;
use flextrack_service::Strategy;
use flextrack_shared::wire::FrameType;
use flextrack_tests::{InProcessService, unique};
use serde_json::json;
use std::time::{Duration, Instant};

pub(crate) fn latency(
    nodes: usize,
    seconds: f64,
    channel: &str,
    strat: Strategy,
    sensor_hz: f64,
) -> anyhow::Result<serde_json::Value> {
    let params = channel_params(channel)?;
    let sensor = sensor_rate(sensor_hz)?;
    println!(
        "latency: node reply received by the service -> visible to a subscriber in another thread ({nodes} nodes, {}, channel {channel})",
        strat.name()
    );
    println!(
        "{:<10} {:<10} {:>9} {:>9} {:>9} {:>8}",
        "topic", "wakeup", "p50_us", "p99_us", "max_us", "samples"
    );
    let mut rows = Vec::new();
    for mode in ["busy-poll", "waitset"] {
        let u = unique("bench-lat");
        // The time frame carries the sensor's clock: the latency from the sample to the
        // subscriber is measured from it.
        let emu = flextrack_sim::Emulator::start(&flextrack_sim::SimConfig {
            channel: params,
            sensor_rate: sensor,
            frames: vec![FrameType::Time, FrameType::Quaternion],
            ..u.sim(nodes)
        })?;
        let mut cfg = u.service();
        cfg.strategy = strat;
        if params.is_some() {
            // As in `acquisition`: probe the nodes' address pool, not the whole /24.
            cfg.scan[0].prefix = if nodes <= 30 { 27 } else { 26 };
        }
        let svc = InProcessService::start(cfg);
        let ipc = Ipc::new(&u.topics, "bench")?;
        std::thread::sleep(Duration::from_millis(if params.is_some() {
            4000
        } else {
            1500
        }));
        let cal = emu.truth.calibration();
        ipc.send_calibration(&cal.to_request(), Duration::from_secs(2))?
            .answered()
            .context("the service did not answer the calibration")?;
        let sub = ipc.node_samples_subscriber()?;
        let skel = ipc.skeleton_subscriber()?;
        let (mut lat_s, mut lat_k, mut lat_sensor) = (Vec::new(), Vec::new(), Vec::new());
        let start = Instant::now();
        while start.elapsed().as_secs_f64() < seconds {
            if mode == "waitset" {
                sub.wait(Duration::from_millis(5));
            }
            while let Some(b) = sub.try_receive()? {
                let t = now_ns();
                let now_emu = emu.now();
                for s in b.as_slice() {
                    lat_s.push(t.saturating_sub(s.receive_time_ns) as f64 / 1e3);
                    // The sensor's clock counts from the emulator's start (within a day).
                    if s.has(flextrack_shared::payload::sample_flags::HAS_TIME)
                        && !s.has(flextrack_shared::payload::sample_flags::REPEAT)
                    {
                        let sampled = f64::from(s.sensor_time_ms) / 1e3;
                        lat_sensor.push((now_emu - sampled) * 1e6);
                    }
                }
            }
            while let Some(f) = skel.try_receive()? {
                let t = now_ns();
                // Skeleton age: from the newest node sample it contains.
                let newest = f
                    .segments
                    .iter()
                    .filter(|p| p.valid == 1)
                    .map(|p| p.data_age_us)
                    .min()
                    .unwrap_or(0);
                lat_k.push(t.saturating_sub(f.time_ns) as f64 / 1e3 + f64::from(newest));
            }
        }
        for (topic, v) in [
            ("samples", &mut lat_s),
            ("skeleton", &mut lat_k),
            ("sensor->sub", &mut lat_sensor),
        ] {
            v.sort_by(f64::total_cmp);
            let (p50, p99, max) = (
                pct(v, 0.5),
                pct(v, 0.99),
                v.last().copied().unwrap_or(f64::NAN),
            );
            println!(
                "{topic:<10} {mode:<10} {p50:>9.1} {p99:>9.1} {max:>9.1} {:>8}",
                v.len()
            );
            rows.push(json!({"topic": topic, "wakeup": mode, "p50_us": p50, "p99_us": p99, "max_us": max, "samples": v.len()}));
        }
        drop(svc);
        emu.stop();
    }
    Ok(json!({"latency": rows}))
}

//! A walk's features: per node (unary) and per pair of nodes, from its recording.

use super::*;
use nalgebra::Vector3;

/// Reads the features of a walk.
pub fn analyse(rec: &Recording) -> Result<Analysis, MotionError> {
    let rate = rec.rate_hz;
    if rec.duration_s() < 6.0 {
        return Err(MotionError::TooShort(rec.duration_s()));
    }
    let h = ((0.02 * rate).round() as usize).max(1);
    let mut rates = rates_with_baseline(rec, h);
    let m = rates.first().map_or(0, Vec::len);
    let nodes = rates.len();
    let acc_world = world_accelerations(rec, m, h);
    // The shared turn (median yaw rate, smoothed) out.
    let turn: Vec<f64> = (0..m)
        .map(|t| {
            let mut z: Vec<f64> = rates.iter().map(|r| r[t].z).collect();
            z.sort_by(f64::total_cmp);
            z[z.len() / 2]
        })
        .collect();
    let turn = moving_average(&turn, ((0.3 * rate) as usize).max(1));
    let world_rates = rates.clone();
    let horizontal: Vec<Vec<f64>> = rates
        .iter()
        .map(|r| r.iter().map(|w| w.x.hypot(w.y)).collect())
        .collect();
    for r in &mut rates {
        for (w, c) in r.iter_mut().zip(&turn) {
            w.z -= c;
        }
    }
    let yaw: Vec<Vec<f64>> = rates
        .iter()
        .map(|r| r.iter().map(|w| w.z).collect())
        .collect();
    let rate_dps: Vec<f64> = rates
        .iter()
        .map(|r| rms(r.iter().map(|w| w.norm())).to_degrees())
        .collect();
    let fastest = rate_dps.iter().copied().fold(0.0, f64::max);
    if fastest < 25.0 {
        return Err(MotionError::NoWalking(fastest));
    }
    // The lateral axis: the main axis of all nodes' horizontal rates over a second around each
    // tick, its sign kept by continuity (held where nothing swings).
    let (mut cxx, mut cyy, mut cxy) = (vec![0.0; m], vec![0.0; m], vec![0.0; m]);
    for r in &rates {
        for t in 0..m {
            cxx[t] += r[t].x * r[t].x;
            cyy[t] += r[t].y * r[t].y;
            cxy[t] += r[t].x * r[t].y;
        }
    }
    let win = ((0.5 * rate) as usize).max(1);
    let (cxx, cyy, cxy) = (
        moving_average(&cxx, win),
        moving_average(&cyy, win),
        moving_average(&cxy, win),
    );
    let mut lateral = Vec::with_capacity(m);
    let mut prev: Option<Vector3<f64>> = None;
    for t in 0..m {
        let a = 0.5 * (2.0 * cxy[t]).atan2(cxx[t] - cyy[t]);
        let mut v = Vector3::new(a.cos(), a.sin(), 0.0);
        let strength = cxx[t] + cyy[t];
        let aniso =
            ((cxx[t] - cyy[t]).powi(2) + 4.0 * cxy[t] * cxy[t]).sqrt() / strength.max(1e-12);
        match prev {
            Some(p) if aniso < 0.3 => v = p,
            Some(p) if v.dot(&p) < 0.0 => v = -v,
            _ => {}
        }
        prev = Some(v);
        lateral.push(v);
    }
    let lever = lever_arms(rec, &world_rates, &acc_world, h, &lateral);
    drop(world_rates);
    // Swing, roll and yaw of every node.
    let dt = 1.0 / rate;
    let hp = ((1.0 * rate) as usize).max(1);
    let mut swing = Vec::with_capacity(nodes);
    let mut roll = Vec::with_capacity(nodes);
    let mut sag = Vec::with_capacity(nodes);
    let mut speed = Vec::with_capacity(nodes);
    for r in &rates {
        let s: Vec<f64> = r.iter().zip(&lateral).map(|(w, l)| w.dot(l)).collect();
        let ro: Vec<f64> = r
            .iter()
            .zip(&lateral)
            .map(|(w, l)| w.dot(&Vector3::z().cross(l)))
            .collect();
        let mut acc = 0.0;
        let theta: Vec<f64> = s
            .iter()
            .map(|v| {
                acc += v * dt;
                acc
            })
            .collect();
        swing.push(high_pass(&theta, hp));
        roll.push(ro);
        sag.push(s);
        speed.push(r.iter().map(|w| w.norm()).collect::<Vec<f64>>());
    }
    // Stride frequency: where the summed swing power peaks, 0.5-1.5 Hz.
    let mut stride_hz = 0.9;
    let mut best = -1.0;
    let mut f = 0.5;
    while f <= 1.5 {
        let p: f64 = swing.iter().map(|x| goertzel_power(x, rate, f)).sum();
        if p > best {
            best = p;
            stride_hz = f;
        }
        f += 0.01;
    }
    let sag_rms: Vec<f64> = sag
        .iter()
        .map(|s| rms(s.iter().copied()).to_degrees())
        .collect();
    let max_sag = sag_rms.iter().copied().fold(1e-9, f64::max);
    let phasors: Vec<(f64, f64)> = swing.iter().map(|x| phasor(x, rate, stride_hz)).collect();
    let unary: Vec<[f64; UNARY]> = (0..nodes)
        .map(|i| {
            let q = &rec.world_from_sensor[i];
            let sp = &speed[i];
            let mean_sp = sp.iter().sum::<f64>() / sp.len().max(1) as f64;
            let sp0: Vec<f64> = sp.iter().map(|v| v - mean_sp).collect();
            let p1 = goertzel_power(&sp0, rate, stride_hz);
            let p2 = goertzel_power(&sp0, rate, 2.0 * stride_hz);
            [
                (sag_rms[i] + 1.0).ln(),
                (rms(roll[i].iter().copied()).to_degrees() + 1.0).ln(),
                (rms(rates[i].iter().map(|w| w.z)).to_degrees() + 1.0).ln(),
                (tilt_spread(q).to_degrees() + 0.5).ln(),
                correlation(&swing[i], &roll[i]),
                ((p2 + 1e-6) / (p1 + 1e-6)).ln(),
                ((sag_rms[i] + 0.5) / max_sag).ln(),
            ]
        })
        .collect();
    let mut pair = vec![vec![[0.0; PAIR]; nodes]; nodes];
    for i in 0..nodes {
        for j in i + 1..nodes {
            let rel = relative_motion(&rec.world_from_sensor[i], &rec.world_from_sensor[j]);
            let (a, b) = (phasors[i], phasors[j]);
            let na = (a.0 * a.0 + a.1 * a.1).sqrt();
            let nb = (b.0 * b.0 + b.1 * b.1).sqrt();
            let cos = if na * nb > 1e-12 {
                (a.0 * b.0 + a.1 * b.1) / (na * nb)
            } else {
                0.0
            };
            let (up, apart) = match (lever[i][j], lever[j][i]) {
                (Some(a), Some(b)) => (0.5 * (a.up - b.up), 0.5 * (a.apart + b.apart)),
                _ => (f64::NAN, f64::NAN),
            };
            let e = [
                (rel.to_degrees() + 0.2).ln(),
                cos,
                correlation(&speed[i], &speed[j]),
                up,
                apart,
            ];
            pair[i][j] = e;
            pair[j][i] = e;
            pair[j][i][3] = -up;
        }
    }
    Ok(Analysis {
        stride_hz,
        unary,
        pair,
        rate_dps,
        lateral,
        swing,
        sagittal: sag,
        rate_hz: rate,
        lever,
        half_baseline: h,
        turn,
        horizontal,
        yaw,
    })
}

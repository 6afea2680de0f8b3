//! Prints mean and spread of every class's feature in every gesture (for tuning gestures).
use flextrack_calib::features::features;
use flextrack_calib::model::TRAINED as GESTURES;
use flextrack_calib_lab::session::simulate;
use flextrack_calib_lab::train::{training_conditions, training_seed};
use flextrack_shared::body::Segment;
fn main() -> anyhow::Result<()> {
    let cond = training_conditions();
    let mut pts: std::collections::BTreeMap<(usize, Segment), Vec<[f64; 2]>> = Default::default();
    for k in 0..100 {
        let s = simulate(training_seed(99, k), &Segment::ALL, &GESTURES, &cond)?;
        for (gi, c) in s.gestures.iter().enumerate() {
            let (f, _) = features(&s.tpose, c);
            for (n, (seg, _)) in s.truth.iter().enumerate() {
                pts.entry((gi, *seg)).or_default().push(f[n].as_array());
            }
        }
    }
    for ((gi, seg), v) in &pts {
        let n = v.len() as f64;
        let mx = v.iter().map(|p| p[0]).sum::<f64>() / n;
        let my = v.iter().map(|p| p[1]).sum::<f64>() / n;
        let sx = (v.iter().map(|p| (p[0] - mx).powi(2)).sum::<f64>() / n).sqrt();
        let sy = (v.iter().map(|p| (p[1] - my).powi(2)).sum::<f64>() / n).sqrt();
        let minx = v.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min);
        let maxx = v.iter().map(|p| p[0]).fold(0.0, f64::max);
        let miny = v.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min);
        let maxy = v.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max);
        println!(
            "{:<12} {:<14} radial {mx:6.3} ±{sx:.3} [{minx:.3},{maxx:.3}]  rz {my:6.3} ±{sy:.3} [{miny:.3},{maxy:.3}]",
            GESTURES[*gi].name(),
            seg.name()
        );
    }
    Ok(())
}

//! Which nodes held-out walks leave unsure, and against which rival (for work on the motion
//! model).
//!
//!     motion_unsure [SESSIONS] [SEED] [MODEL.json]
//!
//! With `SIDES=1`: every session not bound by the walk alone, with its shoulders' side test.
//! With `Z=1`: only the shoulders' side test on the true binding (offset, standard error, z).
//! With `GIRDLE=1`: only how far the true sternum node sits right of the left shoulder node
//! and left of the right one (metres and standard errors).
//! With `SPARE=1`: every session's least spare margin (how close it came to a node unsure).
//! Sure nodes bound wrong are always printed. `WALK_S=10`: 10 s walks (15 by default);
//! `NOISE2=1`: sensor noise and drift doubled. `ONLY=K`: session K alone, every node printed.
mod common;

use flextrack_calib::walk::{MotionModel, analyse, bind, lateral_offset, lateral_sign};
use flextrack_shared::body::Segment;
use std::collections::BTreeMap;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(100);
    let seed: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(7);
    let model = match args.get(3) {
        Some(p) => serde_json::from_str(&std::fs::read_to_string(p)?)?,
        None => MotionModel::default_model()?,
    };
    let mut rivals: BTreeMap<(Segment, Option<Segment>), (usize, f64)> = BTreeMap::new();
    let (mut all_sure, mut wrong) = (0, 0);
    let only: Option<usize> = std::env::var("ONLY").ok().and_then(|v| v.parse().ok());
    for k in 0..n {
        if only.is_some_and(|o| o != k) {
            continue;
        }
        let s = common::held_out_walk(seed, k)?;
        let a = analyse(&s.recording)?;
        let truth: Vec<Segment> = s.truth.iter().map(|t| t.0).collect();
        let node = |seg: Segment| truth.iter().position(|x| *x == seg).unwrap_or(0);
        let (ls, rs) = (node(Segment::LeftShoulder), node(Segment::RightShoulder));
        let sign = lateral_sign(&a, &truth);
        let off = |i, j| sign.and_then(|sg| lateral_offset(&a, i, j, sg));
        let side = off(ls, rs);
        if std::env::var("GIRDLE").is_ok() {
            let st = node(Segment::Sternum);
            if let (Some((l, ls_se)), Some((r, rs_se))) = (off(ls, st), off(st, rs)) {
                println!("GIRDLE {k} {l:.4} {ls_se:.4} {r:.4} {rs_se:.4}");
            }
            continue;
        }
        if std::env::var("Z").is_ok() {
            match side {
                Some((dx, se)) => println!("Z {k} {dx:.4} {se:.4} {:.2}", dx / se),
                None => println!("Z {k} none"),
            }
            continue;
        }
        let b = bind(&model, &a, &Segment::ALL);
        if only.is_some() {
            for r in &b {
                println!("  node {:2} is {:<14} {r:?}", r.node, truth[r.node].name());
            }
        }
        if std::env::var("SPARE").is_ok() {
            let least = b
                .iter()
                .filter(|r| r.side_test.is_none())
                .map(|r| r.spare)
                .fold(f64::INFINITY, f64::min);
            println!("SPARE {k} {least:.2}");
        }
        if b.iter().all(|r| r.sure) {
            all_sure += 1;
        } else if std::env::var("SIDES").is_ok() {
            println!("session {k}: shoulders left to right {side:?}");
            for x in b.iter().filter(|x| !x.sure) {
                println!(
                    "   {:?} rival {:?} margin {:.1} spare {:.1}",
                    x.segment, x.rival, x.margin, x.spare
                );
            }
        }
        for r in &b {
            if r.segment != truth[r.node] {
                wrong += 1;
                if r.sure {
                    println!(
                        "SURE BUT WRONG session {k}: node {} bound {:?}, is {:?}: {r:?}; shoulders left to right {side:?}",
                        r.node, r.segment, truth[r.node]
                    );
                }
            }
            if r.spare < 0.0 && r.side_test.is_none() {
                let e = rivals.entry((truth[r.node], r.rival)).or_default();
                e.0 += 1;
                e.1 += r.spare;
            }
        }
    }
    println!("{all_sure}/{n} all sure; {wrong} nodes best-bound wrong");
    let mut v: Vec<_> = rivals.into_iter().collect();
    v.sort_by_key(|e| std::cmp::Reverse(e.1.0));
    for ((seg, rival), (c, short)) in v {
        println!(
            "{:<16} rival {:<16} {c:4}  mean short {:.1}",
            seg.name(),
            rival.map_or("-", |r| r.name()),
            short / c as f64
        );
    }
    Ok(())
}

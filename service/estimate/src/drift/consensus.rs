//! The heading the body agrees on: a robust vote of the segments' headings (the median of
//! the core, refined by the votes that agree with it), outliers marked.

use super::*;
use flextrack_shared::body::{SEGMENT_COUNT, Segment};

/// The robust heading of the body from the corrected headings (NaN: no vote), radians.
/// `outlier`: which voters are kept out of the mean (updated: out beyond
/// `2 * AGREE_RAD` from the median, back in within `REJOIN_RAD`).
pub(crate) fn consensus(
    heading: &[f64; SEGMENT_COUNT],
    outlier: &mut [bool; SEGMENT_COUNT],
) -> Option<f64> {
    consensus_of(heading, outlier, true)
}

/// [`consensus`], with `core_first` false: every voter given counts alike (for headings already
/// turned by each segment's own rest posture, so that the drift common to the voters averages
/// over all of them rather than over the trunk and legs alone).
pub(crate) fn consensus_of(
    heading: &[f64; SEGMENT_COUNT],
    outlier: &mut [bool; SEGMENT_COUNT],
    core_first: bool,
) -> Option<f64> {
    let votes = |pick: &dyn Fn(Segment) -> bool,
                 out: &mut [f64; SEGMENT_COUNT],
                 who: &mut [usize; SEGMENT_COUNT]|
     -> usize {
        let mut n = 0;
        for s in Segment::ALL {
            let h = heading[s.index()];
            if h.is_finite() && pick(s) {
                out[n] = h;
                who[n] = s.index();
                n += 1;
            }
        }
        n
    };
    let mut v = [0.0; SEGMENT_COUNT];
    let mut who = [0usize; SEGMENT_COUNT];
    let mut n = if core_first {
        votes(&|s| CORE.contains(&s), &mut v, &mut who)
    } else {
        votes(&|_| true, &mut v, &mut who)
    };
    if n < MIN_CORE_VOTERS {
        n = votes(&|s| !s.is_extremity(), &mut v, &mut who);
    }
    if n < MIN_CORE_VOTERS {
        n = votes(&|_| true, &mut v, &mut who);
    }
    if n < 2 {
        return None;
    }
    let (v, who) = (&mut v[..n], &who[..n]);
    let (sin, cos) = v
        .iter()
        .fold((0.0, 0.0), |(s, c), h| (s + h.sin(), c + h.cos()));
    if (sin * sin + cos * cos).sqrt() < MIN_AGREEMENT * n as f64 {
        return None;
    }
    let centre = sin.atan2(cos);
    for h in v.iter_mut() {
        *h = wrap(*h - centre);
    }
    let mut sorted = [0.0; SEGMENT_COUNT];
    let sorted = &mut sorted[..n];
    sorted.copy_from_slice(v);
    sorted.sort_unstable_by(f64::total_cmp);
    let median = if n % 2 == 1 {
        sorted[n / 2]
    } else {
        0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
    };
    // The mean of the voters that agree with the median: the mean averages the nodes'
    // independent drifts (the median alone would follow the majority's sign of drift). A voter
    // that was far off rejoins only once it has been pulled back close (else, on its way
    // back, it would drag the others towards it).
    let (mut sum, mut weights) = (0.0, 0.0);
    for (d, &i) in v.iter().zip(who) {
        let off = (*d - median).abs();
        if off > 2.0 * AGREE_RAD {
            outlier[i] = true;
        } else if off < REJOIN_RAD {
            outlier[i] = false;
        }
        if !outlier[i] {
            let k = agreement(off);
            sum += k * d;
            weights += k;
        }
    }
    let refined = if weights > 0.0 { sum / weights } else { median };
    let c = wrap(centre + refined);
    c.is_finite().then_some(c)
}

//! Left from right where no heading is shared (6-axis sensors): the turns.
//!
//! A leg seen alone, by a sensor whose heading is a zero of its own, is the mirror image of the
//! other leg: its sagittal swing is the same, its roll and yaw reversed. Which of two mirror
//! images is the left leg is a question of chirality, and the gait's own chirality (how a
//! swing couples with roll) is what the lab's performer and real walkers were found to disagree
//! on (HuGaDB's six walks: the 6-axis model, sure, bound every leg node to the wrong side).
//! The heading cannot tell either: each sensor has its own. What tells is the gait's phase and
//! the turns: the nodes of one leg swing together (in phase), the two legs half a stride apart;
//! and in a turn the inner leg takes the shorter steps, so it swings slower. In a left turn
//! (the shared yaw rate positive, ENU) the left leg is the inner one.
//!
//! [`sides_from_turns`] regresses the difference of the two legs' swing speeds (each leg's
//! nodes' horizontal angular speed, averaged over a stride) on the turn rate (averaged over a
//! stride): a walk whose turns leave the slope clear by [`TURN_T`] standard errors, with at
//! least [`TURN_MIN_DEG`] of turning, decides; any other decides nothing.

use super::{Analysis, moving_average};

/// How many standard errors (one independent sample per stride) the slope must clear.
pub const TURN_T: f64 = 4.0;
/// How much the walk must turn (degrees, either way, summed) for its turns to decide.
pub const TURN_MIN_DEG: f64 = 90.0;

/// What the turns say of two legs' nodes, `a` (bound to one side) and `b` (the other).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TurnSides {
    /// The slope of (speed a - speed b) / (speed a + speed b) on the turn rate (per rad/s):
    /// negative when `a` swings slower in left turns, that is, `a` is the left leg.
    pub slope: f64,
    /// The slope over its standard error.
    pub t: f64,
    /// How much the walk turned, degrees, either way summed.
    pub turned_deg: f64,
}

impl TurnSides {
    /// `Some(true)`: `a` is the left leg; `Some(false)`: the right; `None`: the turns do not
    /// decide.
    pub fn a_is_left(&self) -> Option<bool> {
        (self.t.abs() >= TURN_T && self.turned_deg >= TURN_MIN_DEG).then_some(self.slope < 0.0)
    }
}

/// The turns' word on which of the legs `a` and `b` (node indices, each one leg's) is the left
/// one; `None` without nodes or ticks.
pub fn sides_from_turns(an: &Analysis, a: &[usize], b: &[usize]) -> Option<TurnSides> {
    let m = an.turn.len();
    if a.is_empty() || b.is_empty() || m < 10 {
        return None;
    }
    let half = ((0.5 * an.rate_hz / an.stride_hz.max(0.3)).round() as usize).max(1);
    let leg = |nodes: &[usize]| -> Vec<f64> {
        let sum: Vec<f64> = (0..m)
            .map(|t| {
                nodes
                    .iter()
                    .map(|&i| {
                        an.horizontal
                            .get(i)
                            .and_then(|h| h.get(t))
                            .copied()
                            .unwrap_or(0.0)
                    })
                    .sum::<f64>()
                    / nodes.len() as f64
            })
            .collect();
        moving_average(&sum, half)
    };
    let (sa, sb) = (leg(a), leg(b));
    let r = moving_average(&an.turn, half);
    let d: Vec<f64> = sa
        .iter()
        .zip(&sb)
        .map(|(x, y)| if x + y > 1e-6 { (x - y) / (x + y) } else { 0.0 })
        .collect();
    let n = m as f64;
    let (mr, md) = (r.iter().sum::<f64>() / n, d.iter().sum::<f64>() / n);
    let var_r = r.iter().map(|v| (v - mr).powi(2)).sum::<f64>() / n;
    let cov = r
        .iter()
        .zip(&d)
        .map(|(x, y)| (x - mr) * (y - md))
        .sum::<f64>()
        / n;
    let turned_deg =
        r.iter().map(|v| v.abs()).sum::<f64>() / an.rate_hz * 180.0 / std::f64::consts::PI;
    if var_r <= 1e-12 {
        return Some(TurnSides {
            slope: 0.0,
            t: 0.0,
            turned_deg,
        });
    }
    let slope = cov / var_r;
    let resid = d
        .iter()
        .zip(&r)
        .map(|(y, x)| (y - md - slope * (x - mr)).powi(2))
        .sum::<f64>()
        / n;
    // One independent sample per stride.
    let strides = (n / an.rate_hz * an.stride_hz).max(1.0);
    let se = (resid / (var_r * strides)).sqrt();
    Some(TurnSides {
        slope,
        t: if se > 0.0 { slope / se } else { 0.0 },
        turned_deg,
    })
}

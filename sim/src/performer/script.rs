//! Scripts: activities read from text, one a line.

use super::*;
use flextrack_shared::math::yaw_rotation;
use nalgebra::{Vector2, Vector3};

/// Grounded activities one after the other, each starting in the stance the previous one ended
/// in.
#[derive(Debug, Clone)]
pub struct Script {
    pub(crate) items: Vec<Item>,
    /// Length of one pass, seconds.
    pub(crate) cycle: f64,
    pub(crate) looping: bool,
    /// Where one pass leaves the performer: floor point and heading change.
    pub(crate) net: (Vector2<f64>, f64),
}

#[derive(Debug, Clone)]
pub(crate) struct Item {
    pub(crate) start: f64,
    pub(crate) duration: f64,
    pub(crate) origin: Vector3<f64>,
    pub(crate) heading: f64,
    pub(crate) activity: Activity,
}

impl Script {
    pub(crate) fn new(items: Vec<(Activity, f64)>, looping: bool) -> Result<Script, ScriptError> {
        let mut out = Vec::with_capacity(items.len());
        let mut t = 0.0;
        let mut origin = Vector3::zeros();
        let mut heading = 0.0;
        for (activity, seconds) in items {
            if !activity.is_grounded() {
                return Err(ScriptError::NotGrounded(activity.label()));
            }
            let duration = activity
                .duration()
                .unwrap_or(finite(seconds, 0.0))
                .clamp(0.0, 7.0 * 86_400.0);
            let (o, h) = activity.end_frame();
            out.push(Item {
                start: t,
                duration,
                origin,
                heading,
                activity,
            });
            t += duration;
            origin += yaw_rotation(heading) * Vector3::new(o.x, o.y, 0.0);
            heading += h;
        }
        if out.is_empty() {
            return Err(ScriptError::Empty);
        }
        Ok(Script {
            items: out,
            cycle: t,
            looping: looping && t > 0.0,
            net: (Vector2::new(origin.x, origin.y), heading),
        })
    }

    /// Length of one pass, seconds.
    pub fn cycle(&self) -> f64 {
        self.cycle
    }

    /// The item at `t` seconds into the script: index, time into the item, and the pass.
    pub(crate) fn item_at(&self, t: f64) -> Option<(usize, f64, f64)> {
        let (pass, tc) = if self.looping {
            let k = (t.max(0.0) / self.cycle).floor();
            (k, t - k * self.cycle)
        } else {
            (0.0, t.clamp(0.0, self.cycle))
        };
        let i = self
            .items
            .partition_point(|it| it.start <= tc)
            .saturating_sub(1);
        let it = self.items.get(i)?;
        Some((i, tc - it.start, pass))
    }

    pub(crate) fn rig(&self, d: &Dims, t: f64) -> Rig {
        let Some((i, ti, pass)) = self.item_at(t) else {
            return neutral_rig(d);
        };
        let it = &self.items[i];
        let rig = it
            .activity
            .rig(d, ti, Some(it.duration))
            .unwrap_or_else(|| neutral_rig(d))
            .moved(&it.origin, it.heading);
        if pass < 0.5 {
            return rig;
        }
        // Pass k starts where k passes left the performer: sum of the net move turned by
        // every earlier pass's heading change (a geometric series of rotations).
        let (dd, dh) = self.net;
        let k = pass;
        let offset = if dh.abs() < 1e-9 {
            dd * k
        } else {
            // (1 - w^k) / (1 - w) with w = e^{i dh}, times dd (as complex numbers).
            let (wk_re, wk_im) = ((k * dh).cos(), (k * dh).sin());
            let (num_re, num_im) = (1.0 - wk_re, -wk_im);
            let (den_re, den_im) = (1.0 - dh.cos(), -dh.sin());
            let den = den_re * den_re + den_im * den_im;
            let q_re = (num_re * den_re + num_im * den_im) / den;
            let q_im = (num_im * den_re - num_re * den_im) / den;
            Vector2::new(dd.x * q_re - dd.y * q_im, dd.x * q_im + dd.y * q_re)
        };
        rig.moved(&Vector3::new(offset.x, offset.y, 0.0), k * dh)
    }
}

//! Orientation smoothing for the skeleton: the One Euro filter (Casiez, Roussel and Vogel,
//! "1€ Filter: A Simple Speed-based Low-pass Filter for Noisy Input in Interactive Systems",
//! CHI 2012) on rotations, one per segment.
//!
//! A node's fused orientation jitters by a few tenths of a degree from sample to sample; on a
//! 0.9 m leg that is millimetres per frame, and a planted foot shown from the legs' chains
//! trembles and creeps (the skate of `flextrack-bench motion`). A fixed low-pass filter would
//! trade that for lag in every movement. The One Euro filter adapts its cutoff to the speed:
//! `min_cutoff_hz` while still (strong smoothing), rising by `beta_hz_per_rad_s` per rad/s of
//! angular speed (little lag in a swing). Each step is a slerp from the last output towards the
//! new orientation by `alpha = 1 / (1 + 1 / (2π · cutoff · dt))`; the speed is the angle between
//! the last output and the new orientation over `dt`, itself low-passed at `d_cutoff_hz`.
//!
//! Real time: fixed-size arrays only; [`Smoother::filter`] does not allocate and never panics.
//! A first sample, a gap longer than [`SmoothConfig::max_gap_s`], a time that goes backwards or
//! a non-finite input starts the segment afresh (the output is the input).

use crate::body::SEGMENT_COUNT;
use crate::math::{Rotation, angle_between};
use std::f64::consts::TAU;

/// The filter's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoothConfig {
    /// Cutoff while still, Hz.
    pub min_cutoff_hz: f64,
    /// Added cutoff per rad/s of angular speed, Hz.
    pub beta_hz_per_rad_s: f64,
    /// Cutoff of the speed estimate, Hz.
    pub d_cutoff_hz: f64,
    /// Longer between two samples of a segment starts it afresh, seconds.
    pub max_gap_s: f64,
}

impl Default for SmoothConfig {
    /// Chosen with `flextrack-bench motion` (0.2 deg noise per sample, seeds 101-505): the
    /// worst p95 foot skate 2.06 -> 1.33 cm at +0.1 deg mean orientation error.
    fn default() -> SmoothConfig {
        SmoothConfig {
            min_cutoff_hz: 2.0,
            beta_hz_per_rad_s: 10.0,
            d_cutoff_hz: 1.0,
            max_gap_s: 0.25,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct State {
    out: Rotation,
    speed: f64,
    t: f64,
}

/// One filter per segment (index [`crate::body::Segment::index`]).
#[derive(Debug, Clone)]
pub struct Smoother {
    cfg: SmoothConfig,
    state: [Option<State>; SEGMENT_COUNT],
}

impl Default for Smoother {
    fn default() -> Smoother {
        Smoother::new(SmoothConfig::default())
    }
}

fn alpha(cutoff_hz: f64, dt: f64) -> f64 {
    let a = 1.0 / (1.0 + 1.0 / (TAU * cutoff_hz.max(1e-6) * dt));
    if a.is_finite() {
        a.clamp(0.0, 1.0)
    } else {
        1.0
    }
}

impl Smoother {
    pub fn new(cfg: SmoothConfig) -> Smoother {
        Smoother {
            cfg,
            state: [None; SEGMENT_COUNT],
        }
    }

    pub fn config(&self) -> &SmoothConfig {
        &self.cfg
    }

    /// Forgets every segment (a new calibration: orientations jump).
    pub fn reset(&mut self) {
        self.state = [None; SEGMENT_COUNT];
    }

    /// The smoothed orientation of segment `i` given its orientation `r` at `t_s` (monotonic
    /// seconds). An index out of range, or a non-finite input, is returned unchanged.
    pub fn filter(&mut self, i: usize, t_s: f64, r: Rotation) -> Rotation {
        let Some(slot) = self.state.get_mut(i) else {
            return r;
        };
        if !(t_s.is_finite() && r.coords.iter().all(|c| c.is_finite())) {
            *slot = None;
            return r;
        }
        let fresh = State {
            out: r,
            speed: 0.0,
            t: t_s,
        };
        let Some(s) = slot.as_mut() else {
            *slot = Some(fresh);
            return r;
        };
        let dt = t_s - s.t;
        if dt == 0.0 {
            return s.out;
        }
        if !(dt > 0.0 && dt <= self.cfg.max_gap_s) {
            *slot = Some(fresh);
            return r;
        }
        let speed = angle_between(&s.out, &r) / dt;
        s.speed += (speed - s.speed) * alpha(self.cfg.d_cutoff_hz, dt);
        let cutoff = self.cfg.min_cutoff_hz + self.cfg.beta_hz_per_rad_s * s.speed;
        let out = s.out.slerp(&r, alpha(cutoff, dt));
        s.t = t_s;
        s.out = if out.coords.iter().all(|c| c.is_finite()) {
            out
        } else {
            r
        };
        s.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::rot_x;

    #[test]
    fn still_noise_is_smoothed_and_a_swing_is_followed() {
        let mut f = Smoother::default();
        // Still, with +-0.3 deg of alternating jitter about x at 100 Hz: the output moves by far
        // less.
        let mut worst = 0.0f64;
        for k in 0..500 {
            let t = k as f64 * 0.01;
            let jitter = if k % 2 == 0 { 0.3 } else { -0.3 };
            let out = f.filter(3, t, rot_x(jitter));
            if k > 100 {
                worst = worst.max(angle_between(&out, &Rotation::identity()).to_degrees());
            }
        }
        assert!(worst < 0.1, "still: {worst} deg");
        // A 90 deg swing in 0.3 s (5 rad/s): the output lags it by a few degrees at most and
        // has caught up 50 ms after the end.
        let mut lag = 0.0f64;
        for k in 0..=30 {
            let t = 5.0 + k as f64 * 0.01;
            let target = rot_x(90.0 * k as f64 / 30.0);
            lag = lag.max(angle_between(&f.filter(3, t, target), &target).to_degrees());
        }
        let mut end = 0.0;
        for k in 1..=5 {
            end = angle_between(
                &f.filter(3, 5.3 + k as f64 * 0.01, rot_x(90.0)),
                &rot_x(90.0),
            )
            .to_degrees();
        }
        assert!(lag < 5.0, "lag {lag} deg");
        assert!(end < 1.0, "{end} deg behind 50 ms after the swing");
    }

    #[test]
    fn gaps_bad_times_and_bad_inputs_start_afresh() {
        let mut f = Smoother::default();
        f.filter(0, 0.0, rot_x(0.0));
        // A gap: the new orientation is taken as it is.
        assert_eq!(f.filter(0, 1.0, rot_x(40.0)), rot_x(40.0));
        // Back in time: likewise.
        assert_eq!(f.filter(0, 0.5, rot_x(10.0)), rot_x(10.0));
        // The same time again: the last output.
        assert_eq!(f.filter(0, 0.5, rot_x(20.0)), rot_x(10.0));
        let nan = Rotation::new_unchecked(nalgebra::Quaternion::new(f64::NAN, 0.0, 0.0, 0.0));
        let out = f.filter(0, 0.51, nan);
        assert!(out.coords.iter().any(|c| c.is_nan()));
        // After it, a good input is taken as it is; NaN times and indices out of range too.
        assert_eq!(f.filter(0, 0.52, rot_x(5.0)), rot_x(5.0));
        assert_eq!(f.filter(0, f64::NAN, rot_x(6.0)), rot_x(6.0));
        assert_eq!(f.filter(99, 0.6, rot_x(7.0)), rot_x(7.0));
        f.reset();
        assert_eq!(f.filter(0, 0.7, rot_x(8.0)), rot_x(8.0));
    }
}

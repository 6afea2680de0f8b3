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
//! The speed estimate starts from zero; it is divided by the weight the data has in it so far
//! (the bias correction of an exponential average), so a segment already moving at its first
//! sample is not taken as still for the first second.
//!
//! Real time: fixed-size arrays only; [`Smoother::filter`] does not allocate and never panics.
//! A first sample, a gap longer than [`SmoothConfig::max_gap_s`], a time that goes backwards or
//! a non-finite input starts the segment afresh (the output is the input). The service calls
//! it every frame with each node's latest sample, so with the samples' times
//! ([`Smoother::filter_sample`]) a sample that comes after a silence of the node (several of
//! its usual intervals) starts it afresh too: blended with the pose from before the silence it
//! would show motion long past as current, with a fresh sample's age.

use flextrack_shared::body::SEGMENT_COUNT;
use flextrack_shared::math::{Rotation, angle_between};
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
    /// Longer between two calls for a segment starts it afresh, seconds.
    pub max_gap_s: f64,
    /// With sample times ([`Smoother::filter_sample`]): a new sample this many of the
    /// segment's usual intervals after the last one, and at least `min_sample_gap_s`,
    /// starts it afresh.
    pub sample_gap_intervals: f64,
    pub min_sample_gap_s: f64,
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
            sample_gap_intervals: 4.0,
            min_sample_gap_s: 0.02,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct State {
    out: Rotation,
    /// The low-passed speed, started from zero, and how much of it is data rather than that
    /// zero start (the filter's gain so far): `speed / weight` is the speed estimate.
    speed: f64,
    weight: f64,
    t: f64,
    /// The sample time of the last input and the segment's usual interval between samples
    /// (low-passed; 0 until known), seconds; NaN without sample times.
    sample_t: f64,
    interval: f64,
}

/// One filter per segment (index [`flextrack_shared::body::Segment::index`]).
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

/// Sample times closer than this are the same sample (ages count in microseconds).
const SAME_SAMPLE_S: f64 = 2e-4;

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
        self.filter_sample(i, t_s, f64::NAN, r)
    }

    /// [`Smoother::filter`] for an input that comes from a sample taken at `sample_t_s` (the
    /// same clock; the same sample again, frame after frame, until the next). A sample that
    /// comes long after the last one (the node went quiet, the loop stalled) starts the
    /// segment afresh: smoothing it against the old pose would show motion long past as if it
    /// were current.
    pub fn filter_sample(&mut self, i: usize, t_s: f64, sample_t_s: f64, r: Rotation) -> Rotation {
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
            weight: 0.0,
            t: t_s,
            sample_t: sample_t_s,
            interval: 0.0,
        };
        let Some(s) = slot.as_mut() else {
            *slot = Some(fresh);
            return r;
        };
        if sample_t_s.is_finite() && s.sample_t.is_finite() {
            let gap = sample_t_s - s.sample_t;
            // A new sample (the same one comes again each frame until the next).
            if gap > SAME_SAMPLE_S {
                let limit =
                    (self.cfg.sample_gap_intervals * s.interval).max(self.cfg.min_sample_gap_s);
                if s.interval > 0.0 && gap > limit {
                    *slot = Some(State {
                        interval: s.interval,
                        ..fresh
                    });
                    return r;
                }
                s.interval = if s.interval > 0.0 {
                    s.interval + (gap.min(limit) - s.interval) * 0.1
                } else {
                    gap.min(self.cfg.min_sample_gap_s)
                };
                s.sample_t = sample_t_s;
            }
        } else {
            s.sample_t = sample_t_s;
        }
        let dt = t_s - s.t;
        if dt == 0.0 {
            return s.out;
        }
        if !(dt > 0.0 && dt <= self.cfg.max_gap_s) {
            *slot = Some(fresh);
            return r;
        }
        let speed = angle_between(&s.out, &r) / dt;
        let a = alpha(self.cfg.d_cutoff_hz, dt);
        s.speed += (speed - s.speed) * a;
        s.weight += (1.0 - s.weight) * a;
        // Without the correction a segment already moving when its first sample comes would
        // be taken as still for the first 1 / d_cutoff seconds and lag far behind.
        let speed = if s.weight > 0.0 {
            s.speed / s.weight
        } else {
            s.speed
        };
        let cutoff = self.cfg.min_cutoff_hz + self.cfg.beta_hz_per_rad_s * speed;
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
    use flextrack_shared::pose::rot_x;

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

    /// A node's first sample can come in mid-swing (a node that answers late, or after a
    /// gap): the output follows at once, rather than as if the segment had been still.
    #[test]
    fn a_segment_already_moving_at_its_first_sample_is_followed() {
        let mut f = Smoother::default();
        // 5 rad/s about x, at 1 kHz, from the first sample.
        let mut worst = 0.0f64;
        for k in 0..300 {
            let t = 2.0 + k as f64 * 0.001;
            let target = rot_x((5.0 * k as f64 * 0.001).to_degrees());
            let out = f.filter(4, t, target);
            if k >= 20 {
                worst = worst.max(angle_between(&out, &target).to_degrees());
            }
        }
        // Taken as still at first, it lags by 1.6 deg 20 ms in, and only gets under 0.4 deg
        // after 300 ms.
        assert!(worst < 0.5, "{worst} deg behind");
    }

    /// Frames at 1 kHz, samples at 200 Hz of a segment turning at 4 rad/s, and no sample for
    /// 70 ms (the node went quiet): the first sample after it is shown as it is, not blended
    /// with the pose of 70 ms ago. Without sample times the filter cannot tell.
    #[test]
    fn a_sample_after_a_silence_is_not_blended_with_the_old_pose() {
        let run = |with_times: bool| {
            let mut f = Smoother::default();
            let mut behind = 0.0f64;
            for k in 0..600 {
                let t = k as f64 * 0.001;
                // The latest sample: every 5 ms, none between 0.3 and 0.37 s.
                let mut ks = k - k % 5;
                if (300..370).contains(&ks) {
                    ks = 295;
                }
                let ts = ks as f64 * 0.001;
                let r = rot_x((4.0 * ts).to_degrees());
                let out = if with_times {
                    f.filter_sample(2, t, ts, r)
                } else {
                    f.filter(2, t, r)
                };
                if k == 370 {
                    behind = angle_between(&out, &r).to_degrees();
                }
            }
            behind
        };
        let (with, without) = (run(true), run(false));
        assert!(with < 0.01, "{with} deg");
        assert!(without > 5.0, "{without} deg");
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

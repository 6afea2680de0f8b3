//! Heading drift correction for the skeleton (issue #13, "heading that stays true").
//!
//! The JY901's fused yaw drifts, each node on its own (about 0.5 deg/min either way), and
//! magnetic disturbance indoors adds steps or ramps of 10-40 deg on a few nodes for tens of
//! seconds. Tilt is held by gravity; heading is not. What ties the headings together is the body:
//! when the subject stands still in a neutral posture (T-pose, arms hanging, relaxed standing),
//! every segment's forward axis (`y`, see [`flextrack_shared::body`]) points the way the subject faces. A
//! rotation about the forward axis (an arm hanging down instead of out) leaves that axis where
//! it is, so one heading definition serves every neutral posture: the horizontal direction of the
//! segment's `y` axis ([`flextrack_shared::math::heading_of`]).
//!
//! [`DriftCorrector::update`], once per skeleton frame:
//!
//! 1. **Rest.** Every live segment must turn slower than [`DriftConfig::rest_rate_rad_s`] for
//!    [`DriftConfig::rest_settle_s`]. In motion nothing changes (the corrections are frozen,
//!    never a jump); the settle time keeps the end of a movement out.
//! 2. **Consensus.** The robust heading of the body, from the corrected headings of the pelvis,
//!    sternum, thighs and shanks (the segments that face forward in any standing posture): the
//!    mean of those within 3 deg of their median (fading out by 6 deg; one that was further
//!    off rejoins only once it is back within 0.5 deg). The mean averages the nodes'
//!    independent drifts; the median keeps a segment that is far off out of it. With fewer
//!    than three of those live, the other segments vote too.
//! 3. **Pull.** Each live segment whose corrected heading deviates from the consensus by less
//!    than a gate ([`DriftConfig::gate_rad`]; [`DriftConfig::extremity_gate_rad`] for head,
//!    hands and feet, which are often turned on purpose) is pulled back with the time constant
//!    [`DriftConfig::time_constant_s`], full strength up to half the gate and fading to nothing
//!    at the gate, never faster than [`DriftConfig::max_rate_rad_s`]. A head turned to look
//!    around, or a foot turned out far, is left alone; drift, which grows slowly, is always
//!    inside the gate.
//! 4. **Posture.** Head, shoulders, arms, hands and feet are pulled towards the consensus plus
//!    their own posture, and vote in the consensus turned back by it, so that the drift common
//!    to the voters averages over all seventeen nodes rather than the six of trunk and legs
//!    (with six, four or five drifting the same way carry the whole body with them). The
//!    posture is zero after a calibration (its pose defines every heading) and is refined over
//!    the first 30 s of rest and, apart, of slow motion (hands trail in a walk), while the
//!    drift is still small.
//! 5. **Zero sum.** The pulls of one frame are moved by their mean, so that the corrections
//!    sum to zero: what the corrector sees is each node's drift relative to the others, and an
//!    estimate of that which sums to zero leaves the body where the mean of all the nodes has
//!    it. (A median-based consensus alone sits with the majority: with twelve nodes drifting
//!    one way and five the other, the body turned with the twelve.) Only the part of a
//!    correction a node could have drifted since the calibration (1 deg/min relative) counts;
//!    beyond it is a step (a magnetic disturbance, a strap that slipped), pulled back without
//!    moving the others.
//!
//! The output is one yaw per segment (radians, about the world vertical, ENU `z`), applied on
//! the left: `corrected = yaw_rotation(c[i]) * world_from_segment[i]`. What the corrector can
//! not see is the drift common to all nodes (the consensus itself moves with their mean drift,
//! about 0.5 deg/min divided by the square root of the number of nodes); `flextrack-calib reset`
//! re-anchors that.
//!
//! Real time: the corrector holds fixed-size arrays only; [`DriftCorrector::update`] does not
//! allocate, lock or do I/O, and never panics. Non-live segments, non-finite rotations, rates or
//! times are ignored (a non-live segment keeps its correction for when its node comes back).

use flextrack_shared::body::{SEGMENT_COUNT, Segment};
use flextrack_shared::math::{Rotation, wrap_pi, yaw_rotation};
use std::f64::consts::PI;

mod consensus;
use consensus::{consensus, consensus_of};

/// The corrector's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriftConfig {
    /// A segment turning slower than this is still, rad/s (the node's gyro, magnitude).
    pub rest_rate_rad_s: f64,
    /// How long the trunk and legs must be still before corrections move, seconds.
    pub rest_settle_s: f64,
    /// Time constant of the pull towards the consensus, seconds.
    pub time_constant_s: f64,
    /// Fastest a correction may change, rad/s.
    pub max_rate_rad_s: f64,
    /// Pelvis, sternum, shoulders, arms, legs: a heading further than this from the consensus
    /// is left alone, radians (the pull fades from half of it).
    pub gate_rad: f64,
    /// Head, hands and feet: the same, smaller (they are often turned on purpose), radians.
    pub extremity_gate_rad: f64,
    /// Two frames further apart than this (a stall, a pause) restart the rest detection,
    /// seconds.
    pub max_gap_s: f64,
    /// In motion, trunk and legs turning slower than this are still pulled (walking, turning),
    /// rad/s; faster, nothing moves.
    pub motion_rate_rad_s: f64,
    /// The pull in motion, seconds (0: none).
    pub motion_time_constant_s: f64,
    /// Head, hands and feet are pulled this many times slower (they are turned on purpose
    /// often; the slow pull averages that out).
    pub extremity_slower: f64,
}

impl Default for DriftConfig {
    fn default() -> DriftConfig {
        DriftConfig {
            rest_rate_rad_s: 0.1,
            rest_settle_s: 0.75,
            time_constant_s: 20.0,
            max_rate_rad_s: 2f64.to_radians(),
            gate_rad: 40f64.to_radians(),
            extremity_gate_rad: 25f64.to_radians(),
            max_gap_s: 0.5,
            motion_rate_rad_s: 4.0,
            motion_time_constant_s: 40.0,
            extremity_slower: 1.5,
        }
    }
}

/// The segments that face forward in any standing posture: the consensus is theirs.
const CORE: [Segment; 6] = [
    Segment::Pelvis,
    Segment::Sternum,
    Segment::LeftUpperLeg,
    Segment::LeftLowerLeg,
    Segment::RightUpperLeg,
    Segment::RightLowerLeg,
];

/// Segments pulled in slow motion too: the trunk and legs (the consensus), the arms, which
/// swing about the body's side axis and so keep facing forward on average, and (more
/// slowly, against their learned rest posture) head, hands and feet, which face the way the
/// body walks on average.
const IN_MOTION: [Segment; SEGMENT_COUNT] = [
    Segment::Pelvis,
    Segment::Sternum,
    Segment::LeftUpperLeg,
    Segment::LeftLowerLeg,
    Segment::RightUpperLeg,
    Segment::RightLowerLeg,
    Segment::LeftShoulder,
    Segment::LeftUpperArm,
    Segment::LeftForearm,
    Segment::RightShoulder,
    Segment::RightUpperArm,
    Segment::RightForearm,
    Segment::Head,
    Segment::LeftHand,
    Segment::RightHand,
    Segment::LeftFoot,
    Segment::RightFoot,
];

/// Fewest voters for a consensus (below it, every live segment votes; below two, nothing moves).
const MIN_CORE_VOTERS: usize = 3;
/// Voters this close to the median count fully in the consensus's mean, radians; beyond, less,
/// and not at all from twice as far.
const AGREE_RAD: f64 = 3.0 * PI / 180.0;
/// A voter left out of the mean (further than `2 * AGREE_RAD`) rejoins within this, radians.
const REJOIN_RAD: f64 = 0.5 * PI / 180.0;
/// Fastest a node drifts relative to the others on average, rad/s (twice the JY901's 0.5
/// deg/min: two nodes drifting opposite ways). What the corrections hold beyond it since the
/// calibration is a step, not drift (see [`DriftCorrector::step_zero_sum`]).
const RELATIVE_DRIFT_RAD_S: f64 = 1.0 * PI / 180.0 / 60.0;
/// Horizontal part a segment's forward axis needs for its heading to count (0.5: at least
/// 30 deg away from the vertical).
const MIN_HORIZONTAL: f64 = 0.5;
/// The voters' headings must agree at least this much (mean resultant length) to be a posture.
const MIN_AGREEMENT: f64 = 0.5;

fn wrap(a: f64) -> f64 {
    let w = wrap_pi(a);
    if w.is_finite() { w } else { 0.0 }
}

/// Heading (radians, 0 north, counter-clockwise) of a segment's forward axis, when it is
/// horizontal enough to mean something.
fn forward_heading(r: &Rotation) -> Option<f64> {
    let f = r * nalgebra::Vector3::y();
    let h = (f.x * f.x + f.y * f.y).sqrt();
    (h.is_finite() && h >= MIN_HORIZONTAL).then(|| (-f.x).atan2(f.y))
}

fn finite_rotation(r: &Rotation) -> bool {
    r.coords.iter().all(|c| c.is_finite())
}

/// How much a voter `d` from the median counts in the consensus's mean.
fn agreement(d: f64) -> f64 {
    let d = d.abs();
    if d <= AGREE_RAD {
        1.0
    } else if d < 2.0 * AGREE_RAD {
        2.0 - d / AGREE_RAD
    } else {
        0.0
    }
}

/// How much of the pull a deviation gets: all of it up to half the gate, fading to none at it.
fn weight(deviation: f64, gate: f64) -> f64 {
    let d = deviation.abs();
    if gate.is_nan() || gate <= 0.0 || d >= gate {
        0.0
    } else if d <= 0.5 * gate {
        1.0
    } else {
        2.0 * (1.0 - d / gate)
    }
}

/// The heading drift corrector of one skeleton. See the module documentation.
#[derive(Debug, Clone)]
pub struct DriftCorrector {
    cfg: DriftConfig,
    /// Yaw per segment, radians, in `(-π, π]`.
    corrections: [f64; SEGMENT_COUNT],
    last_t: Option<f64>,
    /// When every live segment became still (this rest), seconds.
    still_since: Option<f64>,
    /// Whether the last frame moved corrections.
    correcting: bool,
    /// Voters kept out of the consensus's mean until they are back.
    outlier: [bool; SEGMENT_COUNT],
    /// The subject's own posture, at rest ([`REST`]) and in slow motion ([`MOTION`]): each
    /// segment's heading relative to the trunk and legs' consensus (a foot turned out, hands
    /// trailing in a walk, the head's mean direction).
    posture: [[Learned; SEGMENT_COUNT]; 2],
    /// The part of each correction that is drift (the rest is steps), radians. Each round of
    /// [`Self::step_zero_sum`] changes it by shares that sum to zero over the segments that
    /// took part, as the corrections themselves do.
    drift_part: [f64; SEGMENT_COUNT],
    /// When the first frame since the calibration came, seconds.
    since: Option<f64>,
}

/// Index of [`DriftCorrector::posture`] for the body at rest.
const REST: usize = 0;
/// Index of [`DriftCorrector::posture`] for the body in slow motion (walking, turning).
const MOTION: usize = 1;

/// A segment's heading relative to the consensus, learned from a prior: the calibration's pose
/// defines every segment's heading as the body's ([`POSTURE_PRIOR_S`] seconds of zero), and
/// the first [`POSTURE_LEARN_S`] seconds after it (at rest, or in motion, each its own) refine
/// it. Learning early is what makes it right: the drift is still small then (0.5 deg/min).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Learned {
    /// Sum of deviation·dt, radian-seconds.
    sum: f64,
    /// Seconds, the prior's included.
    time: f64,
}

impl Learned {
    const PRIOR: Learned = Learned {
        sum: 0.0,
        time: POSTURE_PRIOR_S,
    };

    /// Radians.
    fn value(&self) -> f64 {
        self.sum / self.time.max(1e-9)
    }

    fn learn(&mut self, deviation: f64, dt: f64) {
        if self.time < POSTURE_PRIOR_S + POSTURE_LEARN_S && deviation.is_finite() {
            self.sum += deviation * dt;
            self.time += dt;
        }
    }
}

/// Weight of the calibration's pose in each learned posture, seconds.
const POSTURE_PRIOR_S: f64 = 5.0;
/// Seconds of rest (and, apart, of slow motion) over which each segment's posture is learned:
/// long enough that looking around averages out, short against the drift.
const POSTURE_LEARN_S: f64 = 30.0;

impl Default for DriftCorrector {
    fn default() -> DriftCorrector {
        DriftCorrector::new(DriftConfig::default())
    }
}

impl DriftCorrector {
    pub fn new(cfg: DriftConfig) -> DriftCorrector {
        DriftCorrector {
            cfg,
            corrections: [0.0; SEGMENT_COUNT],
            last_t: None,
            still_since: None,
            correcting: false,
            outlier: [false; SEGMENT_COUNT],
            posture: [[Learned::PRIOR; SEGMENT_COUNT]; 2],
            drift_part: [0.0; SEGMENT_COUNT],
            since: None,
        }
    }

    pub fn config(&self) -> &DriftConfig {
        &self.cfg
    }

    /// Forgets everything (a new calibration: its strapping already re-aligned the headings).
    pub fn reset(&mut self) {
        self.corrections = [0.0; SEGMENT_COUNT];
        self.last_t = None;
        self.still_since = None;
        self.correcting = false;
        self.outlier = [false; SEGMENT_COUNT];
        self.posture = [[Learned::PRIOR; SEGMENT_COUNT]; 2];
        self.drift_part = [0.0; SEGMENT_COUNT];
        self.since = None;
    }

    /// One skeleton frame. `t_s`: monotonic seconds. Per segment (index [`Segment::index`]):
    /// `world_from_segment` after strapping (before any correction), whether it comes from a
    /// live node, and the node's angular rate magnitude (rad/s). Returns the yaw corrections,
    /// radians about the world vertical, to apply on the left:
    /// `yaw_rotation(c[i]) * world_from_segment[i]`.
    pub fn update(
        &mut self,
        t_s: f64,
        world_from_segment: &[Rotation; SEGMENT_COUNT],
        live: &[bool; SEGMENT_COUNT],
        rate_rad_s: &[f64; SEGMENT_COUNT],
    ) -> &[f64; SEGMENT_COUNT] {
        self.correcting = false;
        if !t_s.is_finite() {
            self.still_since = None;
            return &self.corrections;
        }
        let dt = self.last_t.map_or(0.0, |l| t_s - l);
        self.last_t = Some(t_s);
        self.since.get_or_insert(t_s);
        if !(0.0..=self.cfg.max_gap_s).contains(&dt) {
            // Back in time, or a pause: nobody knows what happened in between.
            self.still_since = None;
            return &self.corrections;
        }
        let mut usable = [false; SEGMENT_COUNT];
        let mut still = [false; SEGMENT_COUNT];
        let mut moving = false;
        for s in Segment::ALL {
            let i = s.index();
            usable[i] =
                live[i] && rate_rad_s[i].is_finite() && finite_rotation(&world_from_segment[i]);
            still[i] = usable[i] && rate_rad_s[i].abs() <= self.cfg.rest_rate_rad_s;
            // The body rests when its trunk and legs do: a head looking around or a hand
            // gesturing does not end the rest (those segments are only left alone themselves).
            if usable[i] && !still[i] && CORE.contains(&s) {
                moving = true;
            }
        }
        // Without trunk or legs, every segment must be still.
        if !CORE.iter().any(|c| usable[c.index()]) {
            moving = (0..SEGMENT_COUNT).any(|i| usable[i] && !still[i]);
        }
        if !usable.iter().any(|u| *u) {
            self.still_since = None;
            return &self.corrections;
        }
        if moving {
            self.still_since = None;
            // Walking, turning, bending: the trunk and legs still face the same way on average
            // (the legs swing and the pelvis counter-rotates about it). Pull them, and only
            // them, much more slowly; nothing at all in fast motion (a run, a jump, a fall).
            let slow = CORE.iter().all(|c| {
                let i = c.index();
                !usable[i] || rate_rad_s[i].abs() <= self.cfg.motion_rate_rad_s
            });
            if slow && dt > 0.0 && self.cfg.motion_time_constant_s > 0.0 {
                self.pull_core_in_motion(world_from_segment, &usable, dt);
            }
            return &self.corrections;
        }
        let since = *self.still_since.get_or_insert(t_s);
        if t_s - since < self.cfg.rest_settle_s || dt <= 0.0 {
            return &self.corrections;
        }
        // Corrected headings (a yaw on the left adds to the heading).
        let mut heading = [f64::NAN; SEGMENT_COUNT];
        for s in Segment::ALL {
            let i = s.index();
            if usable[i]
                && let Some(h) = forward_heading(&world_from_segment[i])
            {
                heading[i] = wrap(h + self.corrections[i]);
            }
        }
        let Some(consensus) = consensus(&heading, &mut self.outlier) else {
            return &self.corrections;
        };
        let pull_to = self.all_voters(&heading, REST).unwrap_or(consensus);
        let alpha = 1.0 - (-dt / self.cfg.time_constant_s.max(1e-3)).exp();
        let max_step = self.cfg.max_rate_rad_s.max(0.0) * dt;
        let mut steps = [None; SEGMENT_COUNT];
        for s in Segment::ALL {
            let i = s.index();
            if !heading[i].is_finite() || !still[i] {
                continue;
            }
            let gate = if s.is_extremity() {
                self.cfg.extremity_gate_rad
            } else {
                self.cfg.gate_rad
            };
            // Trunk and legs face forward in any standing posture: their posture is 0.
            let posture = if CORE.contains(&s) {
                0.0
            } else {
                let raw = wrap(heading[i] - consensus);
                let learned = &mut self.posture[REST][i];
                if raw.abs() < gate {
                    learned.learn(raw, dt);
                }
                learned.value()
            };
            let deviation = wrap(heading[i] - pull_to - posture);
            let a = if s.is_extremity() {
                1.0 - (-dt
                    / (self.cfg.extremity_slower.max(1.0) * self.cfg.time_constant_s).max(1e-3))
                .exp()
            } else {
                alpha
            };
            let step = (-weight(deviation, gate) * deviation * a).clamp(-max_step, max_step);
            if step.is_finite() {
                steps[i] = Some(step);
            }
        }
        self.step_zero_sum(&steps);
        &self.corrections
    }

    /// In slow motion: the trunk, legs and arms towards the trunk and legs' consensus, with
    /// [`DriftConfig::motion_time_constant_s`].
    fn pull_core_in_motion(
        &mut self,
        world_from_segment: &[Rotation; SEGMENT_COUNT],
        usable: &[bool; SEGMENT_COUNT],
        dt: f64,
    ) {
        let mut heading = [f64::NAN; SEGMENT_COUNT];
        for s in IN_MOTION {
            let i = s.index();
            if usable[i]
                && let Some(h) = forward_heading(&world_from_segment[i])
            {
                heading[i] = wrap(h + self.corrections[i]);
            }
        }
        let mut outlier = self.outlier;
        let Some(core) = consensus(&heading, &mut outlier) else {
            return;
        };
        let consensus = self.all_voters(&heading, MOTION).unwrap_or(core);
        let a = 1.0 - (-dt / self.cfg.motion_time_constant_s).exp();
        let max_step = self.cfg.max_rate_rad_s.max(0.0) * dt;
        let mut steps = [None; SEGMENT_COUNT];
        for s in IN_MOTION {
            let i = s.index();
            if !heading[i].is_finite() {
                continue;
            }
            let (gate, a) = if s.is_extremity() {
                (
                    self.cfg.extremity_gate_rad,
                    1.0 - (-dt
                        / (self.cfg.extremity_slower.max(1.0) * self.cfg.motion_time_constant_s))
                        .exp(),
                )
            } else {
                (self.cfg.gate_rad, a)
            };
            // Against this subject's own posture in motion (hands trail in a walk).
            let posture = if CORE.contains(&s) {
                0.0
            } else {
                let raw = wrap(heading[i] - core);
                let learned = &mut self.posture[MOTION][i];
                if raw.abs() < gate {
                    learned.learn(raw, dt);
                }
                learned.value()
            };
            let deviation = wrap(heading[i] - consensus - posture);
            let step = (-weight(deviation, gate) * deviation * a).clamp(-max_step, max_step);
            if step.is_finite() {
                steps[i] = Some(step);
            }
        }
        self.step_zero_sum(&steps);
    }

    /// Moves the corrections of the segments that took part (`Some`) by their steps, less the
    /// mean of the steps' drift parts, so that the drift parts of the corrections keep summing
    /// to zero. The drift common to all nodes is invisible; what is visible is each node's
    /// drift relative to the others', and an estimate of it that sums to zero leaves the
    /// body's heading where the mean of the nodes has it. Without this, the pull drags a
    /// minority of nodes drifting one way to the majority drifting the other (a median-based
    /// consensus sits with the majority), and the whole body turns with the majority's drift
    /// rather than the nodes' mean.
    ///
    /// A node's drift part is at most what it could have drifted relative to the others since
    /// the calibration ([`RELATIVE_DRIFT_RAD_S`]); the rest of its correction is a step (a
    /// magnetic disturbance, a strap that slipped), pulled back without moving the others. A
    /// step back takes from that rest first.
    fn step_zero_sum(&mut self, steps: &[Option<f64>; SEGMENT_COUNT]) {
        let elapsed = match (self.since, self.last_t) {
            (Some(s), Some(t)) => t - s,
            _ => 0.0,
        };
        let budget = (RELATIVE_DRIFT_RAD_S * elapsed).max(0.0);
        let mut drift = [0.0; SEGMENT_COUNT];
        let (mut sum, mut n) = (0.0, 0usize);
        for i in 0..SEGMENT_COUNT {
            let Some(step) = steps[i] else { continue };
            let d = self.drift_part[i];
            let other = wrap(self.corrections[i] - d);
            // Undo a step first.
            let undo = if step * other < 0.0 {
                step.clamp(-other.abs(), other.abs())
            } else {
                0.0
            };
            let rest = step - undo;
            let within = if (d + rest).abs() <= budget.max(d.abs()) {
                rest
            } else {
                // Up to the budget, and never back across zero for it.
                let edge = budget.copysign(d + rest) - d;
                if edge * rest > 0.0 { edge } else { 0.0 }
            };
            drift[i] = within;
            sum += within;
            n += 1;
        }
        let mean = if n > 0 { sum / n as f64 } else { 0.0 };
        for i in 0..SEGMENT_COUNT {
            let Some(step) = steps[i] else { continue };
            let move_by = step - mean;
            if move_by.is_finite() && move_by != 0.0 {
                self.corrections[i] = wrap(self.corrections[i] + move_by);
                self.drift_part[i] = wrap(self.drift_part[i] + drift[i] - mean);
                self.correcting = true;
            }
        }
    }

    /// The consensus of every segment whose rest posture is known (trunk and legs: zero), each
    /// heading turned back by it.
    fn all_voters(&self, heading: &[f64; SEGMENT_COUNT], state: usize) -> Option<f64> {
        let mut adjusted = [f64::NAN; SEGMENT_COUNT];
        for s in Segment::ALL {
            let i = s.index();
            if !heading[i].is_finite() {
                continue;
            }
            adjusted[i] = if CORE.contains(&s) {
                heading[i]
            } else {
                wrap(heading[i] - self.posture[state][i].value())
            };
        }
        let mut scratch = [false; SEGMENT_COUNT];
        consensus_of(&adjusted, &mut scratch, false)
    }

    /// The yaw corrections, radians (see [`DriftCorrector::update`]).
    pub fn corrections(&self) -> &[f64; SEGMENT_COUNT] {
        &self.corrections
    }

    /// The correction of the segment of index `i` ([`Segment::index`]) as a rotation; identity
    /// for an index out of range.
    pub fn correction_at(&self, i: usize) -> Rotation {
        self.corrections
            .get(i)
            .map_or_else(Rotation::identity, |c| yaw_rotation(*c))
    }

    /// Segment `s`'s correction as a rotation, to apply on the left of its `world_from_segment`.
    pub fn correction(&self, s: Segment) -> Rotation {
        yaw_rotation(self.corrections[s.index()])
    }

    /// Applies the corrections in place to the live segments (apply before filling segments
    /// without a node from their parents).
    pub fn apply(
        &self,
        world_from_segment: &mut [Rotation; SEGMENT_COUNT],
        live: &[bool; SEGMENT_COUNT],
    ) {
        for i in 0..SEGMENT_COUNT {
            if live[i] && self.corrections[i] != 0.0 {
                world_from_segment[i] = yaw_rotation(self.corrections[i]) * world_from_segment[i];
            }
        }
    }

    /// Whether the subject has been at rest for the settle time (as of the last frame).
    pub fn at_rest(&self) -> bool {
        match (self.still_since, self.last_t) {
            (Some(s), Some(t)) => t - s >= self.cfg.rest_settle_s,
            _ => false,
        }
    }

    /// Whether the last frame moved any correction.
    pub fn correcting(&self) -> bool {
        self.correcting
    }
}

/// A segment's angular rate magnitude (rad/s) from two orientations `dt_s` seconds apart, for
/// nodes that send no angular velocity (frame 0x52): the angle between them over the time.
/// NaN (the segment is then left out of the frame) when `dt_s` is not positive and finite.
pub fn rate_between(earlier: &Rotation, later: &Rotation, dt_s: f64) -> f64 {
    if !(dt_s.is_finite() && dt_s > 0.0) {
        return f64::NAN;
    }
    flextrack_shared::math::angle_between(earlier, later) / dt_s
}

#[cfg(test)]
mod tests;

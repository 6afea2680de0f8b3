//! `--follow-prompts`: the virtual performer obeys the calibration tool's prompts like a person
//! would: after a reaction time of 0.5-1.5 s it moves into the pose it is asked for (about a
//! second of transition) and holds it, swaying slightly. Asked to repeat a pose, it first
//! relaxes its arms, then does the pose again (a new execution, with new variation). Asked to
//! turn on the spot first (several actors taking the poses one after another), it turns about
//! as far as asked while moving into the pose. A prompt for another actor is not its own: it
//! stays as it is. Asked to
//! walk (binding from motion), it walks a path with turns until the next prompt. When the
//! calibration is done (the tool's final prompt, done or failed; or no prompt for
//! [`Reactions::give_up_s`] in the middle of the procedure: the tool is gone) it does what it
//! was told to do afterwards ([`crate::SimConfig::after_calibration`]: walk, play a BVH clip, a
//! script of grounded moves...). A new calibration starting later is followed again.

use crate::performer::Performer;

use flextrack_ipc::Ipc;
use flextrack_shared::payload::{EVERY_ACTOR, Topics, WALK_PROMPT_POSE, prompt_state};
use flextrack_shared::pose::Gesture;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How the performer reacts.
#[derive(Debug, Clone, Copy)]
pub struct Reactions {
    pub min_reaction_s: f64,
    pub max_reaction_s: f64,
    pub transition_s: f64,
    /// Seconds without a prompt, in the middle of a calibration, after which the performer
    /// takes the calibration for over.
    pub give_up_s: f64,
}

impl Default for Reactions {
    fn default() -> Reactions {
        Reactions {
            min_reaction_s: 0.5,
            max_reaction_s: 1.5,
            transition_s: 0.9,
            give_up_s: 60.0,
        }
    }
}

/// Follows prompts until `stop`; `epoch` is the performer's time zero. `actor`: which actor
/// this performer is (a prompt for another actor is not this performer's: it stands still, as
/// asked; the end of the calibration is everybody's). `finale(performer, t)`
/// puts what comes after the calibration on the timeline at `t` seconds.
#[allow(clippy::too_many_arguments)]
pub fn follow(
    topics: &Topics,
    performer: Arc<Performer>,
    epoch: Instant,
    reactions: Reactions,
    actor: u8,
    seed: u64,
    stop: &AtomicBool,
    ready: Option<std::sync::mpsc::Sender<()>>,
    finale: &dyn Fn(&Performer, f64),
) -> Result<(), flextrack_ipc::IpcError> {
    let ipc = Ipc::new(topics, "flextrack-sim-follow")?;
    let prompts = ipc.prompts_subscriber()?;
    if let Some(r) = ready {
        let _ = r.send(());
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xF0_11_0A);
    let mut last_seq = None;
    let mut last_state = 0;
    // When the last prompt came, while a calibration is under way.
    let mut under_way: Option<Instant> = None;
    while !stop.load(Ordering::Relaxed) {
        prompts.wait(Duration::from_millis(50));
        if let Some(since) = under_way
            && since.elapsed().as_secs_f64() > reactions.give_up_s
        {
            under_way = None;
            tracing::warn!(
                "no calibration prompt for {:.0} s: the performer takes the calibration for over",
                reactions.give_up_s
            );
            finale(&performer, epoch.elapsed().as_secs_f64());
        }
        while let Some(p) = prompts.try_receive()? {
            if !matches!(p.state, prompt_state::DONE | prompt_state::FAILED) {
                under_way = Some(Instant::now());
            }
            if last_seq == Some(p.seq) && last_state == p.state {
                continue;
            }
            let mine = p.actor == EVERY_ACTOR || p.actor == actor;
            if !mine && !matches!(p.state, prompt_state::DONE | prompt_state::FAILED) {
                continue;
            }
            let fresh = last_seq != Some(p.seq);
            last_seq = Some(p.seq);
            last_state = p.state;
            let now = epoch.elapsed().as_secs_f64();
            let react = rng.random_range(reactions.min_reaction_s..=reactions.max_reaction_s);
            match p.state {
                prompt_state::WAITING if fresh && p.pose == WALK_PROMPT_POSE => {
                    // Binding from motion: walk about as asked, "with a few turns to the left
                    // and to the right": straight legs of 2.5-5 m joined by turns of 60-150 deg
                    // either way (longer than any recording: the next prompt, the T-pose,
                    // ends it).
                    let mut legs = Vec::new();
                    let mut left = 30.0;
                    while left > 0.5 {
                        let len = rng.random_range(2.5..5.0f64).min(left);
                        let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                        legs.push((len, sign * rng.random_range(60.0..150.0)));
                        left -= len + 1.5;
                    }
                    performer.push(now + react, performer.walk_legs(&legs), 0.8, 0.0);
                }
                prompt_state::WAITING if fresh => {
                    let Some(g) = Gesture::from_id(p.pose) else {
                        continue;
                    };
                    let mut t = now + react;
                    if p.attempt > 1 {
                        performer.push(
                            t,
                            performer.hold(Gesture::ArmsDown),
                            reactions.transition_s,
                            0.0,
                        );
                        t += reactions.transition_s + 0.6;
                    }
                    if p.turn_deg != 0 {
                        // Asked to turn on the spot first: a person turns about as asked
                        // (within 20 deg), taking longer for a bigger turn.
                        let turn = f64::from(p.turn_deg) + rng.random_range(-20.0..=20.0);
                        let took = reactions.transition_s * (1.0 + turn.abs() / 180.0);
                        performer.push(t, performer.hold(g), took, turn.to_radians());
                    } else {
                        performer.push(t, performer.hold(g), reactions.transition_s, 0.0);
                    }
                }
                prompt_state::DONE | prompt_state::FAILED => {
                    under_way = None;
                    finale(&performer, now + react);
                }
                _ => {}
            }
        }
    }
    Ok(())
}

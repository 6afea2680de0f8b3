//! Several actors with the poses (`run --actors N`, issue 30): the actors take the poses one
//! after another while the others stand still, arms down.
//!
//! 1. Everybody stands at rest, arms down (captured).
//! 2. For each actor in turn (the prompts name the actor): turn on the spot to face the other
//!    way and take the T-pose. The nodes that turned with it ([`crate::actors::posing_nodes`]:
//!    at least [`crate::actors::POSING_DEG`], every other node at most
//!    [`crate::actors::STILL_DEG`]) are this actor's; anything between decides nothing. Then the
//!    actor's gestures, classified on their nodes alone as one actor's are, with repeats.
//!    Then back to rest, arms down, for the next actor.
//! 3. One calibration with every actor; nothing is written unless every actor was bound.
//!
//! Actor K is the K-th to take the poses (the order of `--segments` and `--height`).

use super::*;
use crate::actors::posing_nodes;
use crate::classify::NodeResult;
use crate::session::Prompter;
use flextrack_ipc::Subscribing;
use flextrack_shared::calibration::{Actor, NodeBinding};
use flextrack_shared::payload::{EVERY_ACTOR, NodeSamples};

/// How far each actor is asked to turn before their T-pose (face the other way).
const TURN_DEG: i16 = 180;

/// How long everybody has to be at rest at the start before the still capture counts.
const EVERYBODY_SETTLES: Duration = Duration::from_secs(3);

#[allow(clippy::too_many_arguments)]
pub(crate) fn run_pose_actors(
    cfg: &RunConfig,
    ipc: &Ipc,
    samples: &Subscribing<NodeSamples>,
    stop: &AtomicBool,
    stream: &mut Stream,
    prompter: &mut Prompter,
    started: Instant,
) -> Result<RunResult, LiveError> {
    let mut err = std::io::stderr();
    let nodes = stream.nodes.clone();
    let plans = cfg.plans();
    let gestures: Vec<Vec<Gesture>> = plans.iter().map(|p| gestures_for(&p.segments)).collect();
    // At rest; then per actor the T-pose and the gestures; back at rest (all but the last).
    let steps = 1 + gestures.iter().map(|g| 1 + g.len()).sum::<usize>() + plans.len() - 1;
    prompter.set_steps(steps as u16);
    let _ = writeln!(
        err,
        "\nThe {} actors take the poses one after another; while one does, the others stand still, arms down.",
        plans.len()
    );
    prompter.set_actor(EVERY_ACTOR);
    let mut at_rest = capture_asked(
        cfg,
        samples,
        stop,
        Gesture::ArmsDown,
        0,
        1,
        stream,
        prompter,
        &Ask {
            lead: "Everybody: ".into(),
            no_move_needed: true,
            // Whoever is not at rest yet reacts and moves within this (a still hold at once
            // may be somebody who has not reacted yet).
            min_wait: EVERYBODY_SETTLES,
        },
    )?;
    let mut step: u16 = 1;
    let mut free: Vec<usize> = (0..nodes.len()).collect();
    let mut bodies = Vec::with_capacity(plans.len());
    let mut bindings = Vec::with_capacity(nodes.len());
    let mut repeats = 0;
    for (a, plan) in plans.iter().enumerate() {
        let actor = a as u8;
        prompter.set_actor(actor);
        let _ = writeln!(
            err,
            "\nActor {a} ({} segments, {:.2} m): your turn. Everybody else: stand still, arms down.",
            plan.segments.len(),
            plan.height_m
        );
        prompter.set_turn(TURN_DEG);
        let tpose = capture_asked(
            cfg,
            samples,
            stop,
            Gesture::TPose,
            step,
            1,
            stream,
            prompter,
            &Ask {
                lead: format!("Actor {a}: turn on the spot to face the other way, then: "),
                ..Ask::default()
            },
        )?;
        prompter.set_turn(0);
        step += 1;
        let mine = posing_nodes(&free, &[&at_rest, &tpose], plan.segments.len()).map_err(|e| {
            fail(
                prompter,
                format!("nothing written: actor {a}'s nodes cannot be told: {e}"),
            )
        })?;
        let _ = writeln!(
            err,
            "flextrack-calib: actor {a} wears {}",
            named(&nodes, &mine)
        );
        let first_step = step;
        let mut captures = Vec::with_capacity(gestures[a].len());
        for g in &gestures[a] {
            captures.push(capture_asked(
                cfg,
                samples,
                stop,
                *g,
                step,
                1,
                stream,
                prompter,
                &Ask {
                    lead: format!("Actor {a}: "),
                    ..Ask::default()
                },
            )?);
            step += 1;
        }
        let sub = |c: &Capture| Capture {
            pose: c.pose,
            world_from_sensor: mine.iter().map(|&i| c.world_from_sensor[i]).collect(),
            max_deviation_deg: c.max_deviation_deg,
        };
        let body = BodyModel::from_height(plan.height_m);
        let mut attempts: HashMap<Gesture, u8> = gestures[a].iter().map(|g| (*g, 1)).collect();
        let (results, heading): (Vec<NodeResult>, f64) = loop {
            let sub_captures: Vec<Capture> = captures.iter().map(sub).collect();
            match classify(
                &cfg.model,
                &plan.segments,
                &sub(&tpose),
                &sub_captures,
                &gestures[a],
                &body,
            )? {
                Outcome::Bound { nodes, heading, .. } => break (nodes, heading),
                Outcome::Repeat {
                    gesture, reason, ..
                } => {
                    let at = attempts.entry(gesture).or_insert(1);
                    *at += 1;
                    if *at > cfg.max_attempts {
                        return Err(fail(
                            prompter,
                            format!(
                                "nothing written: actor {a} still unsure after {} tries of the {gesture} gesture: {reason}",
                                cfg.max_attempts
                            ),
                        ));
                    }
                    repeats += 1;
                    let _ = writeln!(
                        err,
                        "\nflextrack-calib: actor {a} not sure yet: {reason}. Actor {a}: please do the {gesture} gesture again."
                    );
                    let k = gestures[a].iter().position(|g| *g == gesture).unwrap_or(0);
                    let c = capture_asked(
                        cfg,
                        samples,
                        stop,
                        gesture,
                        first_step + k as u16,
                        *at,
                        stream,
                        prompter,
                        &Ask {
                            lead: format!("Actor {a}: "),
                            ..Ask::default()
                        },
                    )?;
                    if let Some(slot) = captures.iter_mut().find(|c| c.pose == gesture) {
                        *slot = c;
                    }
                }
            }
        };
        for r in &results {
            let _ = writeln!(
                err,
                "  {:<18} {:<14} margin {:.3}",
                nodes[mine[r.node]].to_string(),
                r.segment.name(),
                r.margin
            );
        }
        bodies.push(Actor {
            body_height_m: plan.height_m,
            heading_deg: heading.to_degrees(),
        });
        for r in results {
            bindings.push(NodeBinding {
                node: nodes[mine[r.node]],
                actor,
                segment: r.segment,
                segment_from_sensor: r.segment_from_sensor,
            });
        }
        free.retain(|i| !mine.contains(i));
        if a + 1 < plans.len() {
            // Back at rest: the still reference for the next actor's turn.
            at_rest = capture_asked(
                cfg,
                samples,
                stop,
                Gesture::ArmsDown,
                step,
                1,
                stream,
                prompter,
                &Ask {
                    lead: format!("Actor {a}: done; stand still like the others. "),
                    ..Ask::default()
                },
            )?;
            step += 1;
        }
    }
    prompter.set_actor(EVERY_ACTOR);
    deliver_actors(
        cfg,
        ipc,
        bodies,
        bindings,
        &cfg.model.id,
        started,
        repeats,
        prompter,
    )
}

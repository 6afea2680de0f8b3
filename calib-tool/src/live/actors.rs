//! Several actors from one walk (`run --from-motion --actors N`, issue 30): the walk recorded
//! once for every node; the nodes split into actors by how they turn together
//! ([`crate::walk::split_actors`]); each actor bound by the walk model on their own; the
//! T-pose (and any gesture the walk left) taken by all actors at once; one calibration with
//! every actor.
//!
//! Actors are numbered by the nodes they wear: actor 0 wears the node with the lowest address,
//! actor 1 the lowest of the rest, and so on (the order of `--height`'s list).

use super::*;
use crate::session::Prompter;
use crate::walk::{
    Analysis, MotionBinding, Recording, Settled, analyse, bind, gestures_to_settle, problems,
    settle, split_actors,
};
use flextrack_ipc::Subscribing;
use flextrack_shared::calibration::{Actor, NodeBinding};
use flextrack_shared::payload::NodeSamples;

/// One actor's part of the walk: their nodes (indices into the stream's), the walk of those
/// nodes alone, its analysis and binding.
struct Part {
    nodes: Vec<usize>,
    rec: Recording,
    analysis: Analysis,
    bindings: Vec<MotionBinding>,
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn run_motion_actors(
    cfg: &RunConfig,
    m: &MotionRun,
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
    let actors = plans.len();
    prompter.set_steps(2);
    let _ = writeln!(
        err,
        "\n[1/2] All {actors} actors: walk about for {:.0} s, each on your own path through the room, at your own pace, arms swinging, with a few turns to the left and to the right.",
        m.walk.as_secs_f64()
    );
    prompter.send(
        flextrack_shared::payload::WALK_PROMPT_POSE,
        prompt_state::WAITING,
        0,
        1,
        0.0,
        true,
    );
    let rec = record_walk(cfg, m, samples, stop, stream, prompter)?;
    // Which nodes move together.
    let actor_of =
        split_actors(&rec, actors).map_err(|e| fail(prompter, format!("nothing written: {e}")))?;
    let found: Vec<Vec<usize>> = (0..actors)
        .map(|a| (0..nodes.len()).filter(|&i| actor_of[i] == a).collect())
        .collect();
    let groups = match match_groups(&found, &plans) {
        Some(g) => g,
        None => {
            let sizes: Vec<String> = found
                .iter()
                .map(|g| format!("{} ({})", g.len(), named(&nodes, g)))
                .collect();
            let worn: Vec<String> = plans.iter().map(|p| p.segments.len().to_string()).collect();
            return Err(fail(
                prompter,
                format!(
                    "nothing written: the walk split the nodes into groups of {}, and the actors wear {} (--segments): not a worn set each. Walk apart, each on your own path, or bind with the poses one actor at a time (flextrack-calib run --actors {actors} without --from-motion)",
                    sizes.join(", "),
                    worn.join(" and "),
                ),
            ));
        }
    };
    for (a, g) in groups.iter().enumerate() {
        let _ = writeln!(err, "flextrack-calib: actor {a}: {}", named(&nodes, g));
    }
    // Each actor bound by the walk on their own.
    let mut parts = Vec::with_capacity(actors);
    for (a, (g, plan)) in groups.iter().zip(&plans).enumerate() {
        let sub = rec.subset(g);
        let an = analyse(&sub).map_err(|e| fail(prompter, format!("actor {a}: {e}")))?;
        let issues = problems(&sub, &an);
        if !issues.is_empty() {
            let group: Vec<NodeAddr> = g.iter().map(|&i| nodes[i]).collect();
            return Err(fail(
                prompter,
                format!(
                    "nothing written: actor {a}: {}",
                    problems_text(&issues, &group)
                ),
            ));
        }
        let bindings = bind(&m.model, &an, &plan.segments);
        let segs: Vec<Segment> = bindings.iter().map(|b| b.segment).collect();
        let per_node = m.model.score(&an, &segs) / segs.len().max(1) as f64;
        let _ = writeln!(
            err,
            "flextrack-calib: actor {a}: stride {:.2} Hz; the walk scores {per_node:.1} per node ({})",
            an.stride_hz,
            if m.model.familiar(per_node) {
                "like the walks the model knows"
            } else {
                "UNLIKE the walks the model knows, so nothing of it is trusted"
            },
        );
        for b in &bindings {
            let _ = writeln!(
                err,
                "  {:<18} {:<14} {} (margin {:.1})",
                nodes[g[b.node]].to_string(),
                b.segment.name(),
                if b.sure { "sure" } else { "NOT SURE" },
                b.margin,
            );
        }
        parts.push(Part {
            nodes: g.clone(),
            rec: sub,
            analysis: an,
            bindings,
        });
    }
    // The gestures any actor's walk left unsure: every actor does them, together.
    let mut gestures: Vec<Gesture> = Vec::new();
    for p in &parts {
        for g in gestures_to_settle(&p.bindings) {
            if !gestures.contains(&g) {
                gestures.push(g);
            }
        }
    }
    if !gestures.is_empty() {
        let _ = writeln!(
            err,
            "flextrack-calib: the walk left some nodes unsure; every actor will do {}",
            gestures
                .iter()
                .map(|g| g.name())
                .collect::<Vec<_>>()
                .join(" and ")
        );
    }
    prompter.set_steps(2 + gestures.len() as u16);
    let _ = writeln!(err, "\nAll actors, together:");
    let tpose = capture_pose(cfg, samples, stop, Gesture::TPose, 1, 1, stream, prompter)?;
    let mut captures = Vec::new();
    for (k, g) in gestures.iter().enumerate() {
        captures.push(capture_pose(
            cfg,
            samples,
            stop,
            *g,
            k as u16 + 2,
            1,
            stream,
            prompter,
        )?);
    }
    let mut repeats = 0;
    let mut attempts: HashMap<Gesture, u8> = gestures.iter().map(|g| (*g, 1)).collect();
    let common_heading = !m.six_axis;
    'again: loop {
        let mut bodies = Vec::with_capacity(actors);
        let mut bindings = Vec::with_capacity(nodes.len());
        for (a, p) in parts.iter().enumerate() {
            let height = plans[a].height_m;
            let body = BodyModel::from_height(height);
            let sub = |c: &Capture| Capture {
                pose: c.pose,
                world_from_sensor: p.nodes.iter().map(|&i| c.world_from_sensor[i]).collect(),
                max_deviation_deg: c.max_deviation_deg,
            };
            let sub_captures: Vec<Capture> = captures.iter().map(sub).collect();
            match settle(
                &cfg.model,
                &p.rec,
                &p.analysis,
                &p.bindings,
                &sub(&tpose),
                &sub_captures,
                &body,
                common_heading,
            )? {
                Settled::Bound {
                    nodes: results,
                    heading,
                    ..
                } => {
                    bodies.push(Actor {
                        body_height_m: height,
                        heading_deg: heading.to_degrees(),
                    });
                    for r in results {
                        bindings.push(NodeBinding {
                            node: nodes[p.nodes[r.node]],
                            actor: a as u8,
                            segment: r.segment,
                            segment_from_sensor: r.segment_from_sensor,
                        });
                    }
                }
                Settled::NoHeading(why) => {
                    return Err(fail(prompter, format!("nothing written: actor {a}: {why}")));
                }
                Settled::Repeat { gesture, reason } => {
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
                        "\nflextrack-calib: actor {a} not sure yet. All actors: please do the {gesture} gesture again."
                    );
                    let step = gestures.iter().position(|g| *g == gesture).unwrap_or(0) as u16 + 2;
                    let c = capture_pose(cfg, samples, stop, gesture, step, *at, stream, prompter)?;
                    if let Some(slot) = captures.iter_mut().find(|c| c.pose == gesture) {
                        *slot = c;
                    }
                    continue 'again;
                }
            }
        }
        return deliver_actors(
            cfg,
            ipc,
            bodies,
            bindings,
            &m.model.id,
            started,
            repeats,
            prompter,
        );
    }
}

/// The groups the walk found (in order of their lowest node), each given to the actor whose
/// count of segments it has: actor order, or `None` when the sizes do not match the actors'.
pub(crate) fn match_groups(found: &[Vec<usize>], plans: &[ActorPlan]) -> Option<Vec<Vec<usize>>> {
    let mut taken = vec![false; found.len()];
    let mut out = Vec::with_capacity(plans.len());
    for p in plans {
        let k = (0..found.len()).find(|&k| !taken[k] && found[k].len() == p.segments.len())?;
        taken[k] = true;
        out.push(found[k].clone());
    }
    Some(out)
}

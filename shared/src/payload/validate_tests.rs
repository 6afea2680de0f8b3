//! Tests of the payload validators: what the service publishes passes; what a hostile peer
//! sends (non-physical values, wrong counts, unknown enums, lying flags) is refused, each for
//! its reason.

use super::*;
use std::net::{Ipv4Addr, SocketAddrV4};

const T: u64 = 1_765_627_200_000_000_000;

fn addr(k: u8) -> NodeAddr {
    NodeAddr::from(SocketAddrV4::new(Ipv4Addr::new(127, 0, 1, k), 9250))
}

fn sample() -> NodeSample {
    NodeSample {
        addr: addr(1),
        sequence: 7,
        receive_time_ns: T,
        sample_time_ns: T - 3_000_000,
        quat_wxyz: [1.0, 0.0, 0.0, 0.0],
        acc_g: [0.0, 0.0, 1.0],
        gyro_dps: [1.0, -2.0, 3.0],
        euler_deg: [0.0, 0.0, 90.0],
        flags: sample_flags::HAS_QUATERNION
            | sample_flags::HAS_ACCELERATION
            | sample_flags::HAS_ANGULAR_VELOCITY
            | sample_flags::HAS_EULER
            | sample_flags::HAS_TIME,
        sensor_time_ms: 43_200_000,
        ..NodeSample::default()
    }
}

#[test]
fn a_sample_as_the_service_makes_it_passes() {
    assert_eq!(sample().validate(), Ok(()));
    let mut b = NodeSamples::default();
    for _ in 0..MAX_NODES {
        b.push(sample()).unwrap();
    }
    b.publish_time_ns = T;
    assert_eq!(b.validate(), Ok(()));
}

/// A way to spoil a sample, and the reason it must be refused for.
type Spoiled = (Box<dyn Fn(&mut NodeSample)>, Refusal);

#[test]
fn non_physical_samples_are_refused_for_their_reason() {
    let cases: Vec<Spoiled> = vec![
        (Box::new(|s| s.quat_wxyz[0] = f32::NAN), Refusal::NotFinite),
        (
            Box::new(|s| s.quat_wxyz = [2.0, 0.0, 0.0, 0.0]),
            Refusal::NotUnit,
        ),
        (Box::new(|s| s.quat_wxyz = [0.0; 4]), Refusal::NotUnit),
        (
            Box::new(|s| s.quat_wxyz = [1e38, 0.0, 0.0, 0.0]),
            Refusal::NotUnit,
        ),
        (Box::new(|s| s.acc_g[1] = f32::INFINITY), Refusal::NotFinite),
        (Box::new(|s| s.acc_g[1] = 1e38), Refusal::OutOfRange),
        (Box::new(|s| s.gyro_dps[2] = f32::NAN), Refusal::NotFinite),
        (Box::new(|s| s.euler_deg[0] = 2e34), Refusal::OutOfRange),
        (Box::new(|s| s.flags = 0x7878_7878), Refusal::Flags),
        // Fields set whose flags are off: the record without the quaternion flag that
        // skipped every check.
        (
            Box::new(|s| s.flags &= !sample_flags::HAS_QUATERNION),
            Refusal::Flags,
        ),
        (
            Box::new(|s| s.flags &= !sample_flags::HAS_EULER),
            Refusal::Flags,
        ),
        (Box::new(|s| s.sensor_time_ms = DAY_MS), Refusal::Time),
        (Box::new(|s| s.receive_time_ns = u64::MAX), Refusal::Time),
        (Box::new(|s| s.addr = NodeAddr::UNSET), Refusal::Address),
        (Box::new(|s| s.slot = 1000), Refusal::OutOfRange),
    ];
    for (k, (spoil, why)) in cases.iter().enumerate() {
        let mut s = sample();
        spoil(&mut s);
        assert_eq!(s.validate(), Err(*why), "case {k}: {s:?}");
    }
}

#[test]
fn a_batch_with_a_count_beyond_its_capacity_or_one_bad_sample_is_refused() {
    let mut b = NodeSamples {
        publish_time_ns: T,
        ..NodeSamples::default()
    };
    b.push(sample()).unwrap();
    b.count = 1000;
    assert_eq!(b.validate(), Err(Refusal::Count));
    b.count = 2;
    // The second sample is all zero: no address.
    assert_eq!(b.validate(), Err(Refusal::Address));
    // The service never sends an empty batch.
    b.count = 0;
    assert_eq!(b.validate(), Err(Refusal::Count));
}

fn frame() -> SkeletonFrame {
    let mut f = SkeletonFrame {
        frame: 1,
        time_ns: T,
        calibration_id: 1,
        body_height_m: 1.75,
        heading_deg: 30.0,
        root_position_m: [1.0, 2.0, 0.9],
        root_phase: root_phase::WALKING,
        contacts: contact::LEFT_FOOT,
        ..SkeletonFrame::default()
    };
    for s in f.segments.iter_mut() {
        s.orientation_wxyz = [1.0, 0.0, 0.0, 0.0];
        s.valid = 1;
        s.source = addr(2);
    }
    f
}

#[test]
fn skeleton_frames_are_checked_segment_by_segment() {
    assert_eq!(frame().validate(), Ok(()));
    let mut f = frame();
    f.segments[5].orientation_wxyz = [f32::NAN, 0.0, 0.0, 0.0];
    assert_eq!(f.validate(), Err(Refusal::NotFinite));
    let mut f = frame();
    f.segments[16].position_m = [1e9, 0.0, 0.0];
    assert_eq!(f.validate(), Err(Refusal::OutOfRange));
    let mut f = frame();
    f.root_phase = 9;
    assert_eq!(f.validate(), Err(Refusal::UnknownValue));
    let mut f = frame();
    f.contacts = 0x80;
    assert_eq!(f.validate(), Err(Refusal::Flags));
    let mut f = frame();
    f.body_height_m = f32::NAN;
    assert_eq!(f.validate(), Err(Refusal::NotFinite));
    let mut f = frame();
    f.segments[3].stale = 7;
    assert_eq!(f.validate(), Err(Refusal::Flags));
    let mut f = frame();
    f.actor = MAX_ACTORS as u8 - 1;
    assert_eq!(f.validate(), Ok(()));
    f.actor = MAX_ACTORS as u8;
    assert_eq!(f.validate(), Err(Refusal::OutOfRange));
}

#[test]
fn statistics_events_requests_and_rig_frames_are_checked() {
    let mut st = Statistics {
        time_ns: T,
        count: 1000,
        ..Statistics::default()
    };
    assert_eq!(st.validate(), Err(Refusal::Count));
    st.count = 1;
    st.nodes[0].addr = addr(3);
    st.nodes[0].segment = 255;
    assert_eq!(
        st.validate(),
        Err(Refusal::OutOfRange),
        "bound to no segment, yet an actor's"
    );
    st.nodes[0].actor = 255;
    assert_eq!(st.validate(), Ok(()));
    st.nodes[0].segment = 4;
    st.nodes[0].actor = MAX_ACTORS as u8;
    assert_eq!(st.validate(), Err(Refusal::OutOfRange));
    st.nodes[0].actor = 1;
    assert_eq!(st.validate(), Ok(()));
    st.nodes[0].segment = 255;
    st.nodes[0].actor = 255;
    st.nodes[0].fresh_hz = f32::NAN;
    assert_eq!(st.validate(), Err(Refusal::NotFinite));

    let ev = TableEvent {
        time_ns: T,
        addr: addr(4),
        kind: 99,
        ..TableEvent::default()
    };
    assert_eq!(ev.validate(), Err(Refusal::UnknownValue));
    assert_eq!(
        TableEvent {
            kind: table_event::ADDED,
            ..ev
        }
        .validate(),
        Ok(())
    );
    for (actor, ok) in [
        (0, true),
        (MAX_ACTORS as u8 - 1, true),
        (MAX_ACTORS as u8, false),
        (255, true),
    ] {
        let e = TableEvent {
            kind: table_event::ADDED,
            actor,
            ..ev
        };
        assert_eq!(e.validate().is_ok(), ok, "actor {actor}");
    }

    let mut req = CalibrationRequest {
        actor_count: 1,
        count: 1000,
        ..CalibrationRequest::default()
    };
    req.actors[0].body_height_m = 1.75;
    assert_eq!(req.validate(), Err(Refusal::Count));
    req.count = 1;
    req.bindings[0] = Binding {
        addr: addr(5),
        segment_from_sensor_wxyz: [1.0, 0.0, 0.0, 0.0],
        segment: 3,
        actor: 0,
        _pad: [0; 2],
    };
    assert_eq!(req.validate(), Ok(()));
    req.actors[0].body_height_m = f32::NAN;
    assert_eq!(req.validate(), Err(Refusal::NotFinite));
    req.actors[0].body_height_m = 1.75;
    req.bindings[0].segment = 17;
    assert_eq!(req.validate(), Err(Refusal::UnknownValue));
    req.bindings[0].segment = 3;
    // Actors: at least one, at most MAX_ACTORS, every binding's among them, each body sound.
    req.bindings[0].actor = 1;
    assert_eq!(req.validate(), Err(Refusal::OutOfRange));
    req.actor_count = 2;
    assert_eq!(
        req.validate(),
        Err(Refusal::OutOfRange),
        "actor 1 has height 0"
    );
    req.actors[1].body_height_m = 1.6;
    assert_eq!(req.validate(), Ok(()));
    req.actor_count = 0;
    assert_eq!(req.validate(), Err(Refusal::Count));
    req.actor_count = MAX_ACTORS as u32 + 1;
    assert_eq!(req.validate(), Err(Refusal::Count));

    let mut rig = RigFrame {
        time_ns: T,
        count: 100_000,
        ..RigFrame::default()
    };
    assert_eq!(rig.validate(), Err(Refusal::Count));
    rig.count = 2;
    rig.local_wxyz[0] = [1.0, 0.0, 0.0, 0.0];
    rig.local_wxyz[1] = [0.0, 1.0, 0.0, 0.0];
    assert_eq!(rig.validate(), Ok(()));

    let mut resp = NodeCommandResponse {
        count: 1000,
        ..NodeCommandResponse::default()
    };
    assert_eq!(resp.validate(), Err(Refusal::Count));
    resp.count = 1;
    resp.results[0].addr = addr(6);
    resp.results[0].ok = 1;
    assert_eq!(resp.validate(), Ok(()));
    resp.message = [b'x'; 120];
    assert_eq!(resp.validate(), Err(Refusal::Text));

    let cmd = NodeCommand {
        op: 77,
        ..NodeCommand::default()
    };
    assert_eq!(cmd.validate(), Err(Refusal::UnknownValue));
    let prompt = CalibrationPrompt {
        time_ns: T,
        state: prompt_state::WAITING,
        pose: 200,
        ..CalibrationPrompt::default()
    };
    assert_eq!(prompt.validate(), Err(Refusal::UnknownValue));
    assert_eq!(
        CalibrationPrompt {
            pose: WALK_PROMPT_POSE,
            ..prompt
        }
        .validate(),
        Ok(())
    );
    // The actor asked: one of MAX_ACTORS, or every actor; a turn of at most half a turn.
    let asked = CalibrationPrompt { pose: 0, ..prompt };
    for (actor, turn_deg, ok) in [
        (EVERY_ACTOR, 0, true),
        (MAX_ACTORS as u8 - 1, 180, true),
        (MAX_ACTORS as u8, 0, false),
        (0, -180, true),
        (0, 181, false),
        (0, i16::MIN, false),
    ] {
        assert_eq!(
            CalibrationPrompt {
                actor,
                turn_deg,
                ..asked
            }
            .validate()
            .is_ok(),
            ok,
            "actor {actor}, turn {turn_deg}"
        );
    }
}

#[test]
fn sequence_numbers_cannot_overflow_or_be_steered() {
    let mut c = SequenceCheck::new(MAX_SEQUENCE_AHEAD);
    assert_eq!(c.step(5), SequenceStep::InOrder);
    assert_eq!(c.step(6), SequenceStep::InOrder);
    assert_eq!(c.step(6), SequenceStep::Repeat);
    assert_eq!(c.step(9), SequenceStep::Gap(2));
    // Backwards: a restart, not 10^19 lost.
    assert_eq!(c.step(3), SequenceStep::Reset);
    assert_eq!(c.step(4), SequenceStep::InOrder);
    // Far ahead (a crafted number): a reset too.
    assert_eq!(c.step(u64::MAX - 6), SequenceStep::Reset);
    assert_eq!(c.step(u64::MAX), SequenceStep::Gap(5));
    assert_eq!(c.step(0), SequenceStep::Reset);

    let mut n = NodeSequences::default();
    let mut s = sample();
    for (seq, missing) in [(0, 0), (1, 0), (5, 3), (u64::MAX - 6, 0), (2, 0), (3, 0)] {
        s.sequence = seq;
        assert_eq!(n.missing_before(&s), missing, "{seq}");
    }
    assert_eq!(n.resets, 2);
    // Many addresses: bounded memory, the table starts afresh.
    for k in 0..(3 * MAX_FOLLOWED_NODES) {
        s.addr = NodeAddr::from(SocketAddrV4::new(Ipv4Addr::from(k as u32), 1));
        n.missing_before(&s);
    }
    assert!(n.nodes.len() <= MAX_FOLLOWED_NODES);
}

#[test]
fn counts_and_rate_limits_take_constant_memory() {
    let mut c = RefusalCounts::default();
    for r in Refusal::ALL.iter().cycle().take(100_000) {
        c.add(*r);
    }
    assert_eq!(c.total(), 100_000);
    assert!(c.summary().contains("wrong size: 10000"));
    let mut l = RateLimit::new(5, 1_000_000_000);
    let allowed = (0..100_000u64)
        .filter(|k| l.allow(T + k * 10_000).is_some())
        .count();
    // 100,000 lines over one second: five let through, then the next second's first says
    // how many were held back.
    assert_eq!(allowed, 5);
    assert_eq!(l.allow(T + 2_000_000_000), Some(99_995));
}

//! Every shared-memory payload's type name, size, alignment and field offsets, pinned by a
//! listing in `docs/payload-layouts.txt`: a layout change without a new type-name version
//! fails here, and clients in other languages (docs/topics.md, the Python package) read the
//! same listing. After an intended change (with a new `#[type_name]` version), regenerate it:
//! `FLEXTRACK_UPDATE_LAYOUTS=1 cargo test -p flextrack-shared --test layouts`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use flextrack_shared::payload::*;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use std::fmt::Write as _;

/// The short name of a field's type: `[f32; 4]`, `NodeAddr`, `[[f32; 4]; 64]`.
fn short(type_name: &str) -> String {
    let mut out = String::new();
    let mut word = String::new();
    for c in type_name.chars() {
        if c.is_alphanumeric() || c == '_' || c == ':' {
            word.push(c);
        } else {
            out.push_str(word.rsplit("::").next().unwrap_or(""));
            word.clear();
            out.push(c);
        }
    }
    out.push_str(word.rsplit("::").next().unwrap_or(""));
    out
}

macro_rules! layout {
    ($out:expr, $t:ty { $($f:ident),* $(,)? }) => {{
        let v = <$t as bytemuck::Zeroable>::zeroed();
        // type_name is unsafe only because iceoryx2 trusts what it returns.
        #[allow(unsafe_code)]
        let name = unsafe { <$t as ZeroCopySend>::type_name() };
        writeln!(
            $out,
            "type {} {} size {} align {}",
            name,
            stringify!($t),
            std::mem::size_of::<$t>(),
            std::mem::align_of::<$t>()
        )
        .unwrap();
        let mut fields: Vec<(usize, &str, usize, String)> = vec![$(
            (
                std::mem::offset_of!($t, $f),
                stringify!($f),
                std::mem::size_of_val(&v.$f),
                short(std::any::type_name_of_val(&v.$f)),
            ),
        )*];
        fields.sort();
        let mut end = 0;
        for (offset, field, size, ty) in fields {
            // Contiguous: every byte belongs to a listed field, so a foreign client can mirror
            // the struct from the listing alone.
            assert_eq!(offset, end, "{} is not right after the previous field (missing from the list, or hidden padding)", field);
            writeln!($out, "  {field} {offset} {size} {ty}").unwrap();
            end = offset + size;
        }
        // Every byte belongs to a field: no hidden padding a foreign client could miss.
        assert_eq!(end, std::mem::size_of::<$t>(), "{} has trailing padding", stringify!($t));
    }};
}

fn listing() -> String {
    let mut s = String::from(
        "# flextrack shared-memory payloads: repr(C), little-endian. Checked by\n\
         # `cargo test -p flextrack-shared --test layouts` (see shared/tests/layouts.rs).\n\
         # type <iceoryx2 type name> <Rust name> size <bytes> align <bytes>\n\
         #   <field> <offset> <size> <type>\n",
    );
    layout!(
        s,
        NodeAddr {
            ip,
            port,
            kind,
            sensor
        }
    );
    layout!(
        s,
        NodeSample {
            addr,
            sequence,
            receive_time_ns,
            quat_wxyz,
            acc_g,
            gyro_dps,
            euler_deg,
            flags,
            rtt_us,
            slot,
            _pad,
            sensor_time_ms,
            cycle,
            sample_time_ns
        }
    );
    layout!(
        s,
        NodeSamples {
            batch,
            publish_time_ns,
            count,
            _pad,
            samples
        }
    );
    layout!(
        s,
        SegmentPose {
            orientation_wxyz,
            position_m,
            source,
            data_age_us,
            valid,
            stale,
            _pad
        }
    );
    layout!(
        s,
        SkeletonFrame {
            frame,
            time_ns,
            calibration_id,
            body_height_m,
            heading_deg,
            root_position_m,
            floor_m,
            contacts,
            root_phase,
            actor,
            _pad,
            segments
        }
    );
    layout!(
        s,
        TableEvent {
            time_ns,
            addr,
            table_size,
            slot,
            kind,
            detail,
            actor,
            _pad
        }
    );
    layout!(
        s,
        NodeStats {
            addr,
            queries,
            replies,
            rejected_frames,
            cycles_lost,
            cycles_recovered,
            duplicates,
            ring_refused,
            rate_hz,
            fresh_hz,
            repeat_ratio,
            sensor_hz,
            query_hz,
            loss,
            rtt_p50_us,
            rtt_p99_us,
            silent_ms,
            slot,
            segment,
            protocol,
            actor,
            _pad,
            device
        }
    );
    layout!(
        s,
        DeviceInfo {
            firmware,
            board,
            imu,
            mcu,
            battery_pct,
            rssi_dbm,
            protocol_version,
            _pad
        }
    );
    layout!(
        s,
        Statistics {
            time_ns,
            period_ns,
            unknown_sender,
            malformed,
            published_samples,
            published_skeletons,
            loop_period_p50_us,
            loop_period_p99_us,
            loop_period_max_us,
            loop_interval_us,
            calibration_id,
            count,
            strategy,
            query_window,
            _pad,
            nodes
        }
    );
    layout!(
        s,
        Binding {
            addr,
            segment_from_sensor_wxyz,
            segment,
            actor,
            _pad
        }
    );
    layout!(
        s,
        ActorBody {
            body_height_m,
            heading_deg
        }
    );
    layout!(
        s,
        CalibrationRequest {
            created_unix_ms,
            request_id,
            deadline_ns,
            actor_count,
            count,
            actors,
            model_id,
            bindings,
            _pad
        }
    );
    layout!(
        s,
        CalibrationResponse {
            calibration_id,
            request_id,
            accepted,
            reason
        }
    );
    layout!(
        s,
        CalibrationPrompt {
            seq,
            time_ns,
            progress,
            step,
            steps,
            pose,
            state,
            attempt,
            actor,
            turn_deg,
            _reserved
        }
    );
    layout!(
        s,
        RigFrame {
            frame,
            time_ns,
            count,
            _pad,
            root_position,
            _pad2,
            local_wxyz
        }
    );
    layout!(
        s,
        NodeCommand {
            request_id,
            deadline_ns,
            target,
            op,
            set,
            save,
            identify_s,
            rsw,
            rrate,
            baud,
            _pad,
            _reserved
        }
    );
    layout!(
        s,
        NodeResult {
            addr,
            ok,
            _pad,
            rsw,
            rrate,
            baud,
            _pad2,
            reason
        }
    );
    layout!(
        s,
        NodeCommandResponse {
            request_id,
            count,
            refused,
            message,
            results
        }
    );
    layout!(
        s,
        TakeRequest {
            request_id,
            deadline_ns,
            op,
            _pad,
            name
        }
    );
    layout!(
        s,
        TakeEntry {
            start_ns,
            duration_ns,
            frames,
            recording,
            _pad,
            name,
            timecode
        }
    );
    layout!(
        s,
        TakeResponse {
            request_id,
            refused,
            count,
            message,
            takes
        }
    );
    s
}

/// Doc comments of every `pub` field of every struct in `payload/`: (struct, field) -> text.
fn field_docs() -> std::collections::HashMap<(String, String), String> {
    let src = concat!(
        include_str!("../src/payload/mod.rs"),
        include_str!("../src/payload/samples.rs"),
        include_str!("../src/payload/skeleton.rs"),
        include_str!("../src/payload/nodes.rs"),
        include_str!("../src/payload/calibration.rs"),
        include_str!("../src/payload/rig.rs"),
        include_str!("../src/payload/take.rs"),
    );
    let mut docs = std::collections::HashMap::new();
    let mut current = String::new();
    let mut pending: Vec<String> = Vec::new();
    for line in src.lines() {
        let t = line.trim();
        if let Some(rest) = t.strip_prefix("pub struct ") {
            current = rest.split([' ', '{', '(']).next().unwrap_or("").to_owned();
            pending.clear();
        } else if let Some(d) = t.strip_prefix("///") {
            pending.push(d.trim().to_owned());
        } else if let Some(rest) = t.strip_prefix("pub ")
            && let Some((name, _)) = rest.split_once(':')
            && !name.contains(' ')
            && !current.is_empty()
        {
            docs.insert((current.clone(), name.to_owned()), pending.join(" "));
            pending.clear();
        } else if !t.starts_with("#[") {
            pending.clear();
        }
    }
    docs
}

/// The markdown tables of the listing, one per payload, with each field's meaning.
fn tables(listing: &str) -> String {
    let docs = field_docs();
    let mut out = String::new();
    let mut rust = String::new();
    for line in listing.lines().filter(|l| !l.starts_with('#')) {
        let w: Vec<&str> = line.split_whitespace().collect();
        if line.starts_with("type ") {
            rust = w[2].to_owned();
            writeln!(
                out,
                "\n### `{}` (`{}`, {} bytes, align {})\n\n| field | offset | size | type | meaning |\n|---|---|---|---|---|",
                rust, w[1], w[4], w[6]
            )
            .unwrap();
        } else if w.len() >= 4 {
            let field = w[0];
            let ty = w[3..].join(" ");
            let meaning = docs
                .get(&(rust.clone(), field.to_owned()))
                .map(String::as_str)
                .unwrap_or("");
            let meaning = if field.starts_with('_') && meaning.is_empty() {
                "padding, zero"
            } else {
                meaning
            };
            writeln!(
                out,
                "| `{field}` | {} | {} | `{ty}` | {meaning} |",
                w[1], w[2]
            )
            .unwrap();
        }
    }
    out
}

#[test]
fn docs_topics_md_carries_the_generated_tables() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/topics.md");
    let text = std::fs::read_to_string(path).unwrap();
    let (begin, end) = (
        "<!-- payload tables: generated -->",
        "<!-- end of payload tables -->",
    );
    let (head, rest) = text.split_once(begin).expect("the begin marker");
    let (_, tail) = rest.split_once(end).expect("the end marker");
    let now = format!("{head}{begin}\n{}{end}{tail}", tables(&listing()));
    if std::env::var_os("FLEXTRACK_UPDATE_LAYOUTS").is_some() {
        std::fs::write(path, &now).unwrap();
    }
    assert!(
        std::fs::read_to_string(path).unwrap() == now,
        "docs/topics.md's payload tables are stale: regenerate them with \
         FLEXTRACK_UPDATE_LAYOUTS=1 cargo test -p flextrack-shared --test layouts"
    );
}

#[test]
fn payload_layouts_match_the_pinned_listing() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/payload-layouts.txt");
    let now = listing();
    if std::env::var_os("FLEXTRACK_UPDATE_LAYOUTS").is_some() {
        std::fs::write(path, &now).unwrap();
    }
    let pinned = std::fs::read_to_string(path).unwrap_or_default();
    if pinned != now {
        panic!(
            "the payload layouts changed. A layout change needs a new type-name version \
             (#[type_name(\"flextrack.X.vN+1\")]); then regenerate {path} with \
             FLEXTRACK_UPDATE_LAYOUTS=1 cargo test -p flextrack-shared --test layouts.\n\
             now:\n{now}\npinned:\n{pinned}"
        );
    }
}

#[test]
fn a_type_name_names_its_version() {
    for line in listing().lines().filter(|l| l.starts_with("type ")) {
        let name = line.split(' ').nth(1).unwrap();
        assert!(name.starts_with("flextrack."), "{line}");
        let version = name.rsplit('.').next().unwrap();
        assert!(
            version.starts_with('v') && version[1..].parse::<u32>().is_ok(),
            "{line}"
        );
    }
}

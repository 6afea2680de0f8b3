//! Joint names to body segments: the naming families (flextrack, Mixamo, CMU, Unity,
//! Biovision, Poser, 3ds Max Biped), [`SegmentMapping`] and its hierarchy checks.

use super::*;
use flextrack_shared::body::{SEGMENT_COUNT, Segment};

/// Joint names a file may use for each segment, most specific first (as written in the common
/// families; the mapping compares them without case, separators, namespace or rig prefix, and
/// reads the side from `Left`/`Right`, `L`/`R`, `l`/`r` or a `.L`/`_R` suffix). Covers this
/// project's own names, Mixamo / MotionBuilder / CMU (`LeftArm`, `LeftForeArm`, `LeftUpLeg`,
/// `LeftLeg`), Unity HumanBodyBones (`LeftUpperArm`, `LeftLowerArm`, `LeftLowerLeg`), the
/// Biovision family (`LeftCollar`, `LeftShoulder` = upper arm, `LeftElbow`, `LeftWrist`,
/// `LeftHip`, `LeftKnee`, `LeftAnkle`), Poser/DAZ (`lCollar`, `lShldr`, `lThigh`, `lShin`) and
/// 3ds Max Biped (`Bip01 L Clavicle`, `Bip01 L UpperArm`, `Bip01 L Thigh`, `Bip01 L Calf`).
/// `LeftShoulder` is listed twice: it is the clavicle when the file also names an upper arm,
/// else the upper arm (see [`SegmentMapping::by_name`]).
pub fn segment_name_candidates(s: Segment) -> &'static [&'static str] {
    use Segment::*;
    match s {
        Pelvis => &["Pelvis", "Hips", "Hip", "Root"],
        Sternum => &[
            "Sternum",
            "UpperChest",
            "Chest",
            "Spine2",
            "Thorax",
            "Spine1",
            "Spine",
        ],
        Head => &["Head"],
        LeftShoulder => &["LeftClavicle", "LeftCollar", "LeftShoulder"],
        LeftUpperArm => &[
            "LeftUpperArm",
            "LeftArm",
            "LeftUpArm",
            "lShldr",
            "LeftShoulder",
        ],
        LeftForearm => &["LeftForearm", "LeftLowerArm", "LeftLowArm", "LeftElbow"],
        LeftHand => &["LeftHand", "LeftWrist"],
        RightShoulder => &["RightClavicle", "RightCollar", "RightShoulder"],
        RightUpperArm => &[
            "RightUpperArm",
            "RightArm",
            "RightUpArm",
            "rShldr",
            "RightShoulder",
        ],
        RightForearm => &["RightForearm", "RightLowerArm", "RightLowArm", "RightElbow"],
        RightHand => &["RightHand", "RightWrist"],
        LeftUpperLeg => &["LeftUpperLeg", "LeftUpLeg", "LeftThigh", "LeftHip"],
        LeftLowerLeg => &[
            "LeftLowerLeg",
            "LeftLeg",
            "LeftLowLeg",
            "LeftShin",
            "LeftCalf",
            "LeftKnee",
        ],
        LeftFoot => &["LeftFoot", "LeftAnkle"],
        RightUpperLeg => &["RightUpperLeg", "RightUpLeg", "RightThigh", "RightHip"],
        RightLowerLeg => &[
            "RightLowerLeg",
            "RightLeg",
            "RightLowLeg",
            "RightShin",
            "RightCalf",
            "RightKnee",
        ],
        RightFoot => &["RightFoot", "RightAnkle"],
    }
}

/// A joint name without namespace and case: `mixamorig:LeftArm` -> `leftarm`.
pub fn normalized_joint_name(name: &str) -> String {
    let base = name.rsplit([':', '|']).next().unwrap_or(name);
    base.chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .collect::<String>()
        .to_ascii_lowercase()
}

/// Which joint of a file drives each segment, found by name ([`SegmentMapping::by_name`]).
pub fn map_segments_by_name(bvh: &Bvh) -> [Option<usize>; SEGMENT_COUNT] {
    SegmentMapping::by_name(bvh).joint_of
}

/// The naming convention a file's joint names follow, as far as the mapping could tell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointNaming {
    /// This project's segment names (`Pelvis`, `Sternum`, `LeftUpperArm`, `LeftUpperLeg`).
    Flextrack,
    /// Mixamo (`mixamorig:` prefix): `LeftShoulder` is the clavicle, `LeftArm` the upper arm.
    Mixamo,
    /// CMU / MotionBuilder: `LeftShoulder` clavicle, `LeftArm`, `LeftUpLeg`, `LeftLeg`.
    Cmu,
    /// Unity HumanBodyBones: `LeftShoulder` clavicle, `LeftUpperArm`, `LeftLowerArm`.
    Unity,
    /// Joints named after the joint, not the bone: `LeftCollar` the clavicle, `LeftShoulder`
    /// the upper arm, `LeftElbow`, `LeftWrist`, `LeftHip`, `LeftKnee`, `LeftAnkle` (Biovision).
    Biovision,
    /// Poser / DAZ: `hip`, `abdomen`, `chest`, `lCollar`, `lShldr`, `lForeArm`, `lThigh`, `lShin`.
    Poser,
    /// 3ds Max Biped: `Bip01 Pelvis`, `Bip01 L Clavicle`, `Bip01 L UpperArm`, `Bip01 L Calf`.
    Biped,
    /// None of the above (names matched one by one).
    Other,
}

impl std::fmt::Display for JointNaming {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            JointNaming::Flextrack => "flextrack names",
            JointNaming::Mixamo => "Mixamo names (LeftShoulder = clavicle, LeftArm = upper arm)",
            JointNaming::Cmu => "CMU/MotionBuilder names (LeftShoulder = clavicle, LeftArm = upper arm)",
            JointNaming::Unity => "Unity names (LeftShoulder = clavicle, LeftUpperArm)",
            JointNaming::Biovision => {
                "Biovision names (LeftCollar = clavicle, LeftShoulder = upper arm, LeftElbow, LeftHip, LeftKnee)"
            }
            JointNaming::Poser => "Poser/DAZ names (lCollar, lShldr, lThigh, lShin)",
            JointNaming::Biped => "3ds Max Biped names (Bip01 L Clavicle, Bip01 L UpperArm, Bip01 L Calf)",
            JointNaming::Other => "mixed or unknown names",
        })
    }
}

/// The joints of a file bound to the 17 segments by name, with what the mapping found out on the
/// way. The one mapping both the emulator's BVH playback and the retargeter use.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentMapping {
    /// Joint index (into [`Bvh::joints`]) driving each segment; `None` where the file has no
    /// joint for it (that segment follows its parent).
    pub joint_of: [Option<usize>; SEGMENT_COUNT],
    pub naming: JointNaming,
    /// Bindings that contradict the file's hierarchy, one sentence each (e.g. a forearm joint
    /// that is not below the upper-arm joint): a sign that a name meant something else.
    pub problems: Vec<String>,
}

/// Which side of the body a joint name says, and the rest of the name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct NameParts {
    /// `-1` left, `+1` right, `0` none.
    pub(crate) side: i8,
    /// Lower-case, without side, separators, namespace or rig prefix: `upperarm`, `spine1`.
    pub(crate) base: String,
    /// The name had a 3ds Max Biped prefix (`Bip01`).
    pub(crate) biped: bool,
    /// The name had a Mixamo prefix.
    pub(crate) mixamo: bool,
}

/// Limb words a glued one-letter side prefix may precede (`lShldr`, `rThigh`, `LHipJoint`).
const LIMB_WORDS: &[&str] = &[
    "collar", "clavicle", "shoulder", "shldr", "uparm", "upperarm", "arm", "forearm", "lowerarm",
    "lowarm", "elbow", "hand", "wrist", "thigh", "upleg", "upperleg", "hip", "hipjoint", "leg",
    "lowerleg", "lowleg", "shin", "calf", "knee", "foot", "ankle", "toe", "toes", "toebase",
];

fn is_rig_prefix(token: &str) -> bool {
    let digits_after = |p: &str| {
        token
            .strip_prefix(p)
            .is_some_and(|r| r.chars().all(|c| c.is_ascii_digit()))
    };
    digits_after("bip") || digits_after("mixamorig") || digits_after("character")
}

pub(crate) fn name_parts(name: &str) -> NameParts {
    let base = name.rsplit([':', '|']).next().unwrap_or(name);
    let mixamo = name.to_ascii_lowercase().contains("mixamorig");
    let mut tokens: Vec<String> = base
        .split(|c: char| !c.is_ascii_alphanumeric())
        .filter(|t| !t.is_empty())
        .map(str::to_ascii_lowercase)
        .collect();
    let biped = tokens
        .iter()
        .any(|t| t.starts_with("bip") && is_rig_prefix(t));
    tokens.retain(|t| !is_rig_prefix(t));
    let mut side = 0;
    if let Some(k) = tokens
        .iter()
        .position(|t| matches!(t.as_str(), "l" | "left" | "r" | "right"))
        && tokens.len() > 1
    {
        side = if tokens[k].starts_with('l') { -1 } else { 1 };
        tokens.remove(k);
    }
    let mut joined: String = tokens.concat();
    if side == 0 {
        if let Some(rest) = joined.strip_prefix("left") {
            side = -1;
            joined = rest.to_owned();
        } else if let Some(rest) = joined.strip_prefix("right") {
            side = 1;
            joined = rest.to_owned();
        } else if let Some(rest) = joined.strip_prefix('l').filter(|r| LIMB_WORDS.contains(r)) {
            side = -1;
            joined = rest.to_owned();
        } else if let Some(rest) = joined.strip_prefix('r').filter(|r| LIMB_WORDS.contains(r)) {
            side = 1;
            joined = rest.to_owned();
        }
    }
    NameParts {
        side,
        base: joined,
        biped,
        mixamo,
    }
}

/// A trunk joint between the pelvis and the neck.
fn is_trunk_word(base: &str) -> bool {
    let stem = base.trim_end_matches(|c: char| c.is_ascii_digit());
    matches!(
        stem,
        "sternum" | "chest" | "upperchest" | "spine" | "thorax" | "torso" | "abdomen" | "upperback"
    )
}

impl SegmentMapping {
    /// Binds joints to segments by name, detecting the naming family from the names present:
    /// where a side names an upper arm (`LeftArm`, `LeftUpperArm`, `lShldr`, ...), its
    /// `LeftShoulder` is the clavicle (Mixamo, CMU, Unity, this project); where it does not but
    /// names a collar or an elbow (`LeftCollar`, `LeftShoulder`, `LeftElbow`, `LeftWrist`),
    /// `LeftShoulder` is the upper arm.
    /// The sternum is the trunk joint the arms branch from (the highest spine joint), else the
    /// best trunk name. Each joint drives at most one segment. Every binding is then checked
    /// against the hierarchy ([`SegmentMapping::problems`]).
    pub fn by_name(bvh: &Bvh) -> SegmentMapping {
        use Segment::*;
        let parts: Vec<NameParts> = bvh.joints.iter().map(|j| name_parts(&j.name)).collect();
        let mut joint_of: [Option<usize>; SEGMENT_COUNT] = [None; SEGMENT_COUNT];
        let mut taken = vec![false; bvh.joints.len()];
        // The first joint (in file order) of `side` whose base is one of `words`, tried in order.
        let find = |side: i8, words: &[&str], taken: &[bool]| -> Option<usize> {
            words.iter().find_map(|w| {
                (0..parts.len())
                    .find(|&i| !taken[i] && parts[i].side == side && parts[i].base == *w)
            })
        };
        fn bind(
            joint_of: &mut [Option<usize>; SEGMENT_COUNT],
            taken: &mut [bool],
            s: Segment,
            j: Option<usize>,
        ) {
            if let Some(j) = j {
                joint_of[s.index()] = Some(j);
                taken[j] = true;
            }
        }
        // Pelvis first (a Biped's root `Bip01` has no name left; its child `Bip01 Pelvis` does).
        let pelvis = find(0, &["pelvis", "hips", "hip"], &taken)
            .or_else(|| find(0, &["root"], &taken))
            .or_else(|| (!bvh.joints.is_empty() && parts[0].base.is_empty()).then_some(0));
        bind(&mut joint_of, &mut taken, Pelvis, pelvis);

        const UPPER_ARM: &[&str] = &["upperarm", "arm", "uparm", "shldr", "humerus"];
        let mut shoulder_is_upper_arm = false;
        for (side, segs) in [
            (
                -1i8,
                [
                    LeftShoulder,
                    LeftUpperArm,
                    LeftForearm,
                    LeftHand,
                    LeftUpperLeg,
                    LeftLowerLeg,
                    LeftFoot,
                ],
            ),
            (
                1,
                [
                    RightShoulder,
                    RightUpperArm,
                    RightForearm,
                    RightHand,
                    RightUpperLeg,
                    RightLowerLeg,
                    RightFoot,
                ],
            ),
        ] {
            // `Shoulder` is the upper arm where nothing else is, and the side has a collar or
            // an elbow to go with it (a file with only clavicles keeps them clavicles).
            let names_upper_arm = find(side, UPPER_ARM, &taken).is_some();
            let joint_named = find(
                side,
                &[
                    "collar", "clavicle", "elbow", "forearm", "lowerarm", "lowarm",
                ],
                &taken,
            )
            .is_some();
            if names_upper_arm || !joint_named {
                let u = find(side, UPPER_ARM, &taken);
                bind(&mut joint_of, &mut taken, segs[1], u);
                let c = find(side, &["clavicle", "collar", "shoulder"], &taken);
                bind(&mut joint_of, &mut taken, segs[0], c);
            } else {
                let u = find(side, &["shoulder"], &taken);
                shoulder_is_upper_arm |= u.is_some();
                bind(&mut joint_of, &mut taken, segs[1], u);
                let c = find(side, &["clavicle", "collar"], &taken);
                bind(&mut joint_of, &mut taken, segs[0], c);
            }
            let f = find(side, &["forearm", "lowerarm", "lowarm", "elbow"], &taken);
            bind(&mut joint_of, &mut taken, segs[2], f);
            let h = find(side, &["hand", "wrist"], &taken);
            bind(&mut joint_of, &mut taken, segs[3], h);
            let ul = find(
                side,
                &["upperleg", "upleg", "thigh", "femur", "hip"],
                &taken,
            );
            bind(&mut joint_of, &mut taken, segs[4], ul);
            let ll = find(
                side,
                &["lowerleg", "leg", "lowleg", "shin", "calf", "knee", "tibia"],
                &taken,
            );
            bind(&mut joint_of, &mut taken, segs[5], ll);
            let ft = find(side, &["foot", "ankle"], &taken);
            bind(&mut joint_of, &mut taken, segs[6], ft);
        }

        // Sternum: the trunk joint the arms hang from, else the best trunk name.
        let arm_root = |l: Segment, r: Segment| match (joint_of[l.index()], joint_of[r.index()]) {
            (Some(a), Some(b)) => common_ancestor(bvh, a, b),
            (Some(a), None) | (None, Some(a)) => bvh.joints[a].parent,
            (None, None) => None,
        };
        let branch =
            arm_root(LeftShoulder, RightShoulder).or_else(|| arm_root(LeftUpperArm, RightUpperArm));
        let below_pelvis = |j: usize| pelvis.is_some_and(|p| j != p && is_ancestor(bvh, p, j));
        let mut sternum = None;
        let mut at = branch;
        while let Some(j) = at {
            if taken[j] {
                break;
            }
            if is_trunk_word(&parts[j].base) && parts[j].side == 0 && below_pelvis(j) {
                sternum = Some(j);
                break;
            }
            at = bvh.joints[j].parent;
        }
        let sternum = sternum.or_else(|| {
            find(
                0,
                &[
                    "sternum",
                    "upperchest",
                    "chest",
                    "spine2",
                    "thorax",
                    "spine1",
                    "spine",
                ],
                &taken,
            )
        });
        bind(&mut joint_of, &mut taken, Sternum, sternum);
        let head = find(0, &["head"], &taken);
        bind(&mut joint_of, &mut taken, Head, head);

        let has = |w: &str| parts.iter().any(|p| p.base == w);
        let naming = if parts.iter().any(|p| p.biped) {
            JointNaming::Biped
        } else if parts.iter().any(|p| p.mixamo) {
            JointNaming::Mixamo
        } else if shoulder_is_upper_arm {
            JointNaming::Biovision
        } else if has("shldr") {
            JointNaming::Poser
        } else if has("sternum") || (has("pelvis") && has("upperleg")) {
            JointNaming::Flextrack
        } else if has("upperarm") || has("lowerarm") || has("lowerleg") {
            JointNaming::Unity
        } else if has("upleg") || has("arm") {
            JointNaming::Cmu
        } else {
            JointNaming::Other
        };
        let problems = hierarchy_problems(bvh, &joint_of);
        SegmentMapping {
            joint_of,
            naming,
            problems,
        }
    }

    /// Segments the file has no joint for, in id order.
    pub fn unmapped(&self) -> Vec<Segment> {
        Segment::ALL
            .into_iter()
            .filter(|s| self.joint_of[s.index()].is_none())
            .collect()
    }

    /// How many segments have a joint.
    pub fn mapped_count(&self) -> usize {
        self.joint_of.iter().filter(|j| j.is_some()).count()
    }
}

/// `a` is `b` or one of its ancestors.
fn is_ancestor(bvh: &Bvh, a: usize, b: usize) -> bool {
    let mut at = Some(b);
    // Parents come before children, so the walk ends; the bound guards a malformed tree.
    for _ in 0..=bvh.joints.len() {
        match at {
            Some(j) if j == a => return true,
            Some(j) => at = bvh.joints.get(j).and_then(|x| x.parent),
            None => return false,
        }
    }
    false
}

fn common_ancestor(bvh: &Bvh, a: usize, b: usize) -> Option<usize> {
    let mut at = bvh.joints.get(a)?.parent;
    while let Some(j) = at {
        if is_ancestor(bvh, j, b) {
            return Some(j);
        }
        at = bvh.joints[j].parent;
    }
    None
}

/// Bindings of `joint_of` that contradict the hierarchy of `bvh`: every mapped segment's joint
/// must lie below the joint of its nearest mapped ancestor segment (a forearm below its upper
/// arm, a foot below its lower leg, everything below the pelvis). One sentence per problem.
pub fn hierarchy_problems(bvh: &Bvh, joint_of: &[Option<usize>; SEGMENT_COUNT]) -> Vec<String> {
    let name = |j: usize| bvh.joints.get(j).map_or("?", |x| x.name.as_str());
    let mut out = Vec::new();
    for s in Segment::ALL {
        let Some(j) = joint_of[s.index()] else {
            continue;
        };
        let mut up = s.parent();
        while let Some(p) = up {
            if joint_of[p.index()].is_some() {
                break;
            }
            up = p.parent();
        }
        let Some(p) = up else { continue };
        let Some(pj) = joint_of[p.index()] else {
            continue;
        };
        if pj == j || !is_ancestor(bvh, pj, j) {
            out.push(format!(
                "{s} is bound to joint {:?}, which is not below {p}'s joint {:?}",
                name(j),
                name(pj)
            ));
        }
    }
    out
}

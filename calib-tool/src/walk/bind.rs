//! Binding from a walk: the best assignment of nodes to segments and, for each node, whether
//! every alternative (swaps, look-alike rearrangements, mirror images) is far enough behind.

use super::*;
use flextrack_shared::body::Segment;

/// The trunk group: segments whose nodes turn nearly as one in a walk.
pub(crate) const TRUNK: [Segment; 5] = [
    Segment::Pelvis,
    Segment::Sternum,
    Segment::Head,
    Segment::LeftShoulder,
    Segment::RightShoulder,
];

/// One node's binding from motion.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionBinding {
    pub node: usize,
    pub segment: Segment,
    /// How much worse (log-likelihood) the best other binding of this node scores.
    pub margin: f64,
    /// The segment that other binding would give it.
    pub rival: Option<Segment>,
    /// What the closest call leaves over the margin it needs ([`MotionModel::required`]):
    /// negative, the walk alone cannot bind this node.
    pub spare: f64,
    pub sure: bool,
    /// When its side came from the accelerations ([`lateral_offset`]): the distance between
    /// the pair found (metres) and its standard error.
    pub side_test: Option<(f64, f64)>,
    /// With a 6-axis model, for leg nodes sure of all but their side: what the turns said
    /// ([`sides_from_turns`], `a` the legs bound left), whether or not it decided.
    pub turn_test: Option<TurnSides>,
    /// Not sure, but only of its side: its segment and its leg are right, which leg is the
    /// left one is not known ([`crate::walk::settle`] asks one gesture for it).
    pub side_only: bool,
}

/// The moves tried against a binding: the mirror image of every lateral node, of the arms
/// (with their shoulders) only, of the legs only.
fn mirror_groups(declared: &[Segment]) -> Vec<Vec<Segment>> {
    use Segment::*;
    let arms = [
        LeftShoulder,
        LeftUpperArm,
        LeftForearm,
        LeftHand,
        RightShoulder,
        RightUpperArm,
        RightForearm,
        RightHand,
    ];
    let legs = [
        LeftUpperLeg,
        LeftLowerLeg,
        LeftFoot,
        RightUpperLeg,
        RightLowerLeg,
        RightFoot,
    ];
    let all: Vec<Segment> = arms.iter().chain(&legs).copied().collect();
    let mut groups = vec![all, arms.to_vec(), legs.to_vec()];
    for g in &mut groups {
        g.retain(|s| declared.contains(s) && declared.contains(&s.mirror()));
    }
    groups.retain(|g| !g.is_empty());
    groups
}

/// Segments whose nodes look alike in a walk: the trunk with the shoulders, the arms, the legs.
fn look_alike_groups(declared: &[Segment]) -> Vec<Vec<Segment>> {
    use Segment::*;
    let groups = [
        TRUNK.to_vec(),
        vec![
            LeftUpperArm,
            LeftForearm,
            LeftHand,
            RightUpperArm,
            RightForearm,
            RightHand,
        ],
        vec![
            LeftUpperLeg,
            LeftLowerLeg,
            LeftFoot,
            RightUpperLeg,
            RightLowerLeg,
            RightFoot,
        ],
    ];
    groups
        .into_iter()
        .map(|g| g.into_iter().filter(|s| declared.contains(s)).collect())
        .collect()
}

/// The nodes bound to `group` (when 3 to 6 are), and every rearrangement of their segments
/// among them (the binding itself included).
fn rearrangements(group: &[Segment], segs: &[Segment]) -> Option<(Vec<usize>, Vec<Vec<Segment>>)> {
    let members: Vec<usize> = (0..segs.len())
        .filter(|&i| group.contains(&segs[i]))
        .collect();
    if members.len() < 3 || members.len() > 6 {
        return None;
    }
    let pool: Vec<Segment> = members.iter().map(|&i| segs[i]).collect();
    let alts = permutations(pool.len())
        .into_iter()
        .map(|perm| {
            let mut alt = segs.to_vec();
            for (slot, &p) in members.iter().zip(&perm) {
                alt[*slot] = pool[p];
            }
            alt
        })
        .collect();
    Some((members, alts))
}

/// Every permutation of `0..n` (Heap's algorithm), the identity first.
fn permutations(n: usize) -> Vec<Vec<usize>> {
    let mut a: Vec<usize> = (0..n).collect();
    let mut out = vec![a.clone()];
    let mut c = vec![0usize; n];
    let mut i = 0;
    while i < n {
        if c[i] < i {
            if i % 2 == 0 {
                a.swap(0, i);
            } else {
                a.swap(c[i], i);
            }
            out.push(a.clone());
            c[i] += 1;
            i = 0;
        } else {
            c[i] = 0;
            i += 1;
        }
    }
    out
}

/// `segs` with two nodes swapped, for every pair of nodes.
pub fn swaps(segs: &[Segment]) -> impl Iterator<Item = Vec<Segment>> + '_ {
    let n = segs.len();
    (0..n).flat_map(move |i| {
        (i + 1..n).map(move |j| {
            let mut alt = segs.to_vec();
            alt.swap(i, j);
            alt
        })
    })
}

/// Every binding [`bind`] weighs against `segs` (of `declared`): each swap of two nodes, each
/// rearrangement within a group of look-alikes, each mirror image of [`mirror_groups`].
/// `segs` itself is not among them.
fn alternatives(declared: &[Segment], segs: &[Segment]) -> Vec<Vec<Segment>> {
    let mut out: Vec<Vec<Segment>> = swaps(segs).collect();
    for group in look_alike_groups(declared) {
        if let Some((_, alts)) = rearrangements(&group, segs) {
            out.extend(alts.into_iter().filter(|alt| alt != segs));
        }
    }
    for g in mirror_groups(declared) {
        out.push(mirrored(segs, &g));
    }
    out
}

fn mirrored(segs: &[Segment], group: &[Segment]) -> Vec<Segment> {
    segs.iter()
        .map(|s| if group.contains(s) { s.mirror() } else { *s })
        .collect()
}

/// How far node `j` sits to the right of node `i` (metres) and the standard error, from their
/// lever arms ([`lever_arms`], both ways round). `sign` is [`lateral_sign`]. `None` without
/// accelerations.
pub fn lateral_offset(a: &Analysis, i: usize, j: usize, sign: f64) -> Option<(f64, f64)> {
    let ij = (*a.lever.get(i)?.get(j)?)?;
    let ji = (*a.lever.get(j)?.get(i)?)?;
    Some((sign * 0.5 * (ij.across - ji.across), ij.se.max(ji.se)))
}

/// The two shoulder nodes, which the walk leaves as either-way-round mirror images (the
/// girdle turns as one), are settled by [`lateral_offset`] when the accelerations tell the
/// sides apart clearly: at least 3 cm, and 4 standard errors (over 2,000 held-out walks, seeds
/// 17 and 19, the true offset came out negative twice, at -0.5 and -1.5 standard errors, and
/// below 4 in 9); and only when the pair is sure of everything but the side (every rival of
/// each but its mirror image falls short by what it needs).
fn settle_sides(a: &Analysis, out: &mut [MotionBinding], sure_but_side: &[bool]) {
    let segs: Vec<Segment> = out.iter().map(|b| b.segment).collect();
    let Some(sign) = lateral_sign(a, &segs) else {
        return;
    };
    // The knees' word on which way is right, against the upper arms' (when both are sure):
    // should the right arm sit clearly to the left, the sides are left to the gestures.
    let node = |s: Segment| out.iter().position(|b| b.segment == s && b.sure);
    if let (Some(l), Some(r)) = (node(Segment::LeftUpperArm), node(Segment::RightUpperArm))
        && let Some((dx, se)) = lateral_offset(a, l, r, sign)
        && dx < -3.0 * se
    {
        return;
    }
    for i in 0..out.len() {
        for j in 0..out.len() {
            let (si, sj) = (out[i].segment, out[j].segment);
            // Only the shoulders: they turn with the trunk, as one rigid body, which the lever
            // arm takes them for; a limb's own swing blurs that.
            if i == j
                || si != Segment::LeftShoulder
                || sj != Segment::RightShoulder
                || !sure_but_side[i]
                || !sure_but_side[j]
                || out[i].sure
                || out[j].sure
            {
                continue;
            }
            // i is bound left of j: is it?
            let Some((dx, se)) = lateral_offset(a, i, j, sign) else {
                continue;
            };
            if dx.abs() < 0.03 || dx.abs() < 4.0 * se {
                continue;
            }
            if dx < 0.0 {
                out[i].segment = sj;
                out[j].segment = si;
                out[i].rival = Some(si);
                out[j].rival = Some(sj);
            }
            out[i].sure = true;
            out[j].sure = true;
            out[i].side_test = Some((dx.abs(), se));
            out[j].side_test = Some((dx.abs(), se));
        }
    }
}

/// How clearly the pelvis' rotation must agree with the legs' sides
/// ([`pelvis_rotation_cue`]) for the walk to bind them: the lab's true bindings score 0.32 at
/// the least (150 walks, seed 4000; median 0.50).
pub const PELVIS_CUE: f64 = 0.15;

/// 6-axis: when every leg node is sure of all but its side, the turns decide which leg is
/// which ([`sides_from_turns`]): the legs as bound, or their mirror image; else they stay
/// unsure (for the gestures). Arms and shoulders have no such test and stay unsure.
fn settle_legs_by_turns(a: &Analysis, out: &mut [MotionBinding], sure_but_side: &[bool]) {
    let legs: Vec<usize> = (0..out.len())
        .filter(|&i| out[i].segment.is_leg())
        .collect();
    if legs.is_empty() || legs.iter().any(|&i| !sure_but_side[i]) {
        return;
    }
    let side = |s: i8| -> Vec<usize> {
        legs.iter()
            .copied()
            .filter(|&i| out[i].segment.side() == s)
            .collect()
    };
    let Some(test) = sides_from_turns(a, &side(-1), &side(1)) else {
        return;
    };
    for &i in &legs {
        out[i].turn_test = Some(test);
    }
    let Some(as_bound) = test.a_is_left() else {
        for &i in &legs {
            out[i].side_only = true;
        }
        return;
    };
    for &i in &legs {
        if !as_bound {
            let s = out[i].segment;
            out[i].segment = s.mirror();
            out[i].rival = Some(s);
        }
        out[i].sure = true;
    }
}

/// The most likely binding of nodes to `declared` (one node each, node order as analysed), with
/// every node's margin against its best rival binding.
pub fn bind(model: &MotionModel, a: &Analysis, declared: &[Segment]) -> Vec<MotionBinding> {
    let n = a.unary.len().min(declared.len());
    // Start: the best one-to-one match on the per-node terms alone.
    let weights = pathfinding::matrix::Matrix::from_fn(n, n, |(i, j)| {
        (model.unary[declared[j].index()]
            .log_likelihood(&a.unary[i])
            .clamp(-1e6, 1e6)
            * 1e3)
            .round() as i64
    });
    let (_, start) = pathfinding::kuhn_munkres::kuhn_munkres(&weights);
    let mut segs: Vec<Segment> = start.iter().map(|&j| declared[j]).collect();
    let groups = mirror_groups(declared);
    // Climb: swaps of two nodes and mirror images, while any improves.
    let mut best = model.score(a, &segs);
    for _ in 0..200 {
        let mut improved = false;
        for i in 0..n {
            for j in i + 1..n {
                segs.swap(i, j);
                let s = model.score(a, &segs);
                if s > best + 1e-9 {
                    best = s;
                    improved = true;
                } else {
                    segs.swap(i, j);
                }
            }
        }
        for g in &groups {
            let m = mirrored(&segs, g);
            let s = model.score(a, &m);
            if s > best + 1e-9 {
                best = s;
                segs = m;
                improved = true;
            }
        }
        if !improved {
            break;
        }
    }
    // Within each group of look-alikes (the trunk; the arms; the legs) every permutation, not
    // only swaps: a three-way mix-up is a rival too (and may be the best).
    for group in look_alike_groups(declared) {
        // From the binding as it stands after the groups before.
        let Some((_, alts)) = rearrangements(&group, &segs) else {
            continue;
        };
        for alt in alts {
            let sc = model.score(a, &alt);
            if sc > best + 1e-9 {
                best = sc;
                segs = alt;
            }
        }
    }
    // Margins: the best rival of every node; what it leaves over what that rival needs
    // (`MotionModel::required`), over every rival and over those that are not its mirror image.
    let mut margin = vec![(f64::INFINITY, None); n];
    let mut spare = vec![f64::INFINITY; n];
    let mut spare_beside_mirror = vec![f64::INFINITY; n];
    let mut note = |i: usize, d: f64, rival: Segment, segs: &[Segment]| {
        if d < margin[i].0 {
            margin[i] = (d, Some(rival));
        }
        let left = d - model.required(segs[i], rival);
        spare[i] = spare[i].min(left);
        if rival != segs[i].mirror() {
            spare_beside_mirror[i] = spare_beside_mirror[i].min(left);
        }
    };
    for alt in alternatives(declared, &segs) {
        let d = best - model.score(a, &alt);
        for i in (0..n).filter(|&i| alt[i] != segs[i]) {
            note(i, d, alt[i], &segs);
        }
    }
    // A walk unlike the training walks (another activity, a strange gait): trust nothing.
    let familiar = model.familiar(best / n.max(1) as f64);
    let mut out: Vec<MotionBinding> = (0..n)
        .map(|i| MotionBinding {
            node: i,
            segment: segs[i],
            margin: margin[i].0,
            rival: margin[i].1,
            spare: spare[i],
            // 6-axis: no side from the model.
            sure: familiar && spare[i] >= 0.0 && !(model.six_axis && segs[i].side() != 0),
            side_test: None,
            turn_test: None,
            side_only: false,
        })
        .collect();
    if familiar {
        let sure_but_side: Vec<bool> = spare_beside_mirror.iter().map(|m| *m >= 0.0).collect();
        if model.six_axis {
            // Each leg node in its own leg: exchanging it alone with the node on its mirror
            // segment (a foot of one leg with the shank of the other's chain) must fall short
            // as any rival does; only the legs' mirror image as a whole is the turns' to judge.
            let in_chain: Vec<bool> = (0..n)
                .map(|i| {
                    let Some(j) = (0..n).find(|&j| segs[j] == segs[i].mirror() && j != i) else {
                        return true;
                    };
                    let mut alt = segs.clone();
                    alt.swap(i, j);
                    best - model.score(a, &alt) >= model.required(segs[i], segs[j])
                })
                .collect();
            let sure: Vec<bool> = (0..n).map(|i| sure_but_side[i] && in_chain[i]).collect();
            settle_legs_by_turns(a, &mut out, &sure);
        } else {
            settle_sides(a, &mut out, &sure_but_side);
            // The model's sides rest on the gait's chirality (unary 4); a walker whose limbs
            // couple roll with swing the other way would be mirrored, sure (the lab: 100 of
            // 100 such walkers written mirrored). The pelvis' rotation, which reads no
            // chirality, must agree, or the sides are left to the gestures.
            let bound: Vec<Segment> = out.iter().map(|b| b.segment).collect();
            if pelvis_rotation_cue(a, &bound).is_none_or(|c| c < PELVIS_CUE) {
                for b in out.iter_mut().filter(|b| b.segment.side() != 0) {
                    b.sure = false;
                }
            }
        }
    }
    // Look-alikes stand or fall together: when the walk is unsure of one member of a group, a
    // sure-looking member may hold that one's segment, so none of them is trusted.
    for group in look_alike_groups(declared) {
        if out.iter().any(|b| group.contains(&b.segment) && !b.sure) {
            for b in out.iter_mut().filter(|b| group.contains(&b.segment)) {
                b.sure = false;
            }
        }
    }
    out
}

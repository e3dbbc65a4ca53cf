//! The joint layouts a run can learn and predict, as data: which joints a layout has, which of
//! them form each finger (root to tip) and the palm, which fingers have the four joints the
//! paper's hand dynamics (L_dyn) constrain, and how the layout maps onto the canonical hand.
//!
//! The tree network's branches, the palm viewpoint, L_app and L_dyn all follow from a
//! [`HandLayout`] (paper section 3.1: "the local pose of a finger is its joints plus the palm
//! joints"), so a run trains on a dataset's own joints and writes its predictions in them.
//!
//! This is the one table of every dataset's joints. Two layouts share a joint when both place
//! it on the same canonical joint ([`HandLayout::canonical`]), or, for a joint the canonical
//! hand lacks (NYU's wrist sides, the palm point), when both give it the same name. The union
//! of them all, [`JointLayout::Union24`], lets one run write every dataset's result files.

use std::fmt;
use std::str::FromStr;

use crate::skeleton::{Finger, JOINT_COUNT, Joints};

/// A joint layout by name. One list: [`JointLayout::ALL`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
pub enum JointLayout {
    /// The canonical 21-joint hand (see `Skeleton`): the synthetic hands' labels.
    #[default]
    #[serde(rename = "canonical21")]
    Canonical21,
    /// NYU's 36 labelled joints (`joint_data.mat`).
    #[serde(rename = "nyu36")]
    Nyu36,
    /// NYU's 14 evaluated joints (Tompson et al.), in the order of the field's result files.
    #[serde(rename = "nyu14")]
    Nyu14,
    /// ICVL's 16 joints (`labels.txt`).
    #[serde(rename = "icvl16")]
    Icvl16,
    /// MSRA 2015's 21 joints (`joint.txt`).
    #[serde(rename = "msra21")]
    Msra21,
    /// HANDS2017's 21 joints: MSRA's, in another order (wrist, MCPs, then PIP, DIP, TIP per finger).
    #[serde(rename = "hands21")]
    Hands21,
    /// The union of the joints the datasets evaluate: the canonical 21, then NYU's two wrist
    /// sides and the palm point (which is also ICVL's palm joint). A run in this layout writes
    /// NYU's 14, ICVL's 16, MSRA's 21 and HANDS2017's 21 ([`JointLayout::selection_from`]).
    #[serde(rename = "union24")]
    Union24,
}

/// A joint layout's structure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandLayout {
    /// Which layout this is.
    pub layout: JointLayout,
    /// Joint names, in the layout's order.
    pub names: &'static [&'static str],
    /// Per finger (in [`Finger::ALL`] order) its joints, root to tip.
    pub fingers: [&'static [usize]; 5],
    /// The palm joints: the palm branch's pose, the viewpoint's reference points (at least 3,
    /// not collinear) and the joints added to every finger's local pose. Their centroid is the
    /// crop centre when labels are known ([`HandLayout::palm_centre`]).
    pub palm: &'static [usize],
    /// The four-joint chains (MCP, PIP, DIP, tip) of index, middle, ring and pinky on which
    /// L_dyn acts (paper section 3.3); `None`: the layout's fingers lack the joints.
    pub dynamics: Option<[[usize; 4]; 4]>,
    /// For each canonical joint (`Skeleton` order), its index in this layout; `None`: the
    /// layout does not label it. Joints of the layout that no canonical joint maps to are the
    /// dataset's own (NYU's wrist sides, palm points and second knuckle points, ICVL's palm).
    pub canonical: [Option<usize>; JOINT_COUNT],
}

/// A canonical map where the layout labels every canonical joint.
const fn all(ids: [usize; JOINT_COUNT]) -> [Option<usize>; JOINT_COUNT] {
    let mut out = [None; JOINT_COUNT];
    let mut i = 0;
    while i < JOINT_COUNT {
        out[i] = Some(ids[i]);
        i += 1;
    }
    out
}

/// The canonical map of a layout that lacks some canonical joints, given as (canonical, own).
const fn some(pairs: &[(usize, usize)]) -> [Option<usize>; JOINT_COUNT] {
    let mut out = [None; JOINT_COUNT];
    let mut i = 0;
    while i < pairs.len() {
        out[pairs[i].0] = Some(pairs[i].1);
        i += 1;
    }
    out
}

const IDENTITY: [Option<usize>; JOINT_COUNT] =
    all([0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20]);

const NYU36_NAMES: [&str; 36] = [
    "pinky_tip",
    "pinky_dip",
    "pinky_pip_a",
    "pinky_pip",
    "pinky_mcp_a",
    "pinky_mcp",
    "ring_tip",
    "ring_dip",
    "ring_pip_a",
    "ring_pip",
    "ring_mcp_a",
    "ring_mcp",
    "middle_tip",
    "middle_dip",
    "middle_pip_a",
    "middle_pip",
    "middle_mcp_a",
    "middle_mcp",
    "index_tip",
    "index_dip",
    "index_pip_a",
    "index_pip",
    "index_mcp_a",
    "index_mcp",
    "thumb_tip",
    "thumb_ip",
    "thumb_mcp_a",
    "thumb_mcp",
    "thumb_cmc_a",
    "thumb_cmc",
    "wrist_ulnar",
    "wrist_radial",
    "palm",
    "palm_index",
    "palm_pinky",
    "wrist",
];

const NYU14_NAMES: [&str; 14] = [
    "pinky_tip",
    "pinky_pip",
    "ring_tip",
    "ring_pip",
    "middle_tip",
    "middle_pip",
    "index_tip",
    "index_pip",
    "thumb_tip",
    "thumb_ip",
    "thumb_mcp",
    "wrist_ulnar",
    "wrist_radial",
    "palm",
];

const ICVL16_NAMES: [&str; 16] = [
    "palm",
    "thumb_root",
    "thumb_mid",
    "thumb_tip",
    "index_root",
    "index_mid",
    "index_tip",
    "middle_root",
    "middle_mid",
    "middle_tip",
    "ring_root",
    "ring_mid",
    "ring_tip",
    "pinky_root",
    "pinky_mid",
    "pinky_tip",
];

const MSRA21_NAMES: [&str; 21] = [
    "wrist",
    "index_mcp",
    "index_pip",
    "index_dip",
    "index_tip",
    "middle_mcp",
    "middle_pip",
    "middle_dip",
    "middle_tip",
    "ring_mcp",
    "ring_pip",
    "ring_dip",
    "ring_tip",
    "pinky_mcp",
    "pinky_pip",
    "pinky_dip",
    "pinky_tip",
    "thumb_mcp",
    "thumb_pip",
    "thumb_dip",
    "thumb_tip",
];

/// The canonical hand's names, then NYU's wrist sides and palm point.
const UNION24_NAMES: [&str; 24] = {
    let mut out = [""; 24];
    let mut i = 0;
    while i < JOINT_COUNT {
        out[i] = crate::skeleton::NAMES[i];
        i += 1;
    }
    (out[21], out[22], out[23]) = ("wrist_ulnar", "wrist_radial", "palm");
    out
};

const HANDS21_NAMES: [&str; 21] = [
    "wrist",
    "thumb_mcp",
    "index_mcp",
    "middle_mcp",
    "ring_mcp",
    "pinky_mcp",
    "thumb_pip",
    "thumb_dip",
    "thumb_tip",
    "index_pip",
    "index_dip",
    "index_tip",
    "middle_pip",
    "middle_dip",
    "middle_tip",
    "ring_pip",
    "ring_dip",
    "ring_tip",
    "pinky_pip",
    "pinky_dip",
    "pinky_tip",
];

/// NYU's 14 evaluated joints as indices of its 36 (Tompson et al.'s evaluation script).
pub const NYU14_OF_NYU36: [usize; 14] = [0, 3, 6, 9, 12, 15, 18, 21, 24, 25, 27, 30, 31, 32];

const CANONICAL: HandLayout = HandLayout {
    layout: JointLayout::Canonical21,
    names: &crate::skeleton::NAMES,
    fingers: [&[1, 2, 3, 4], &[5, 6, 7, 8], &[9, 10, 11, 12], &[13, 14, 15, 16], &[17, 18, 19, 20]],
    palm: &[0, 1, 5, 17],
    dynamics: Some([[5, 6, 7, 8], [9, 10, 11, 12], [13, 14, 15, 16], [17, 18, 19, 20]]),
    canonical: IDENTITY,
};

const UNION24: HandLayout = HandLayout {
    layout: JointLayout::Union24,
    names: &UNION24_NAMES,
    fingers: CANONICAL.fingers,
    palm: &[0, 1, 5, 17, 21, 22, 23],
    dynamics: CANONICAL.dynamics,
    canonical: IDENTITY,
};

const NYU36: HandLayout = HandLayout {
    layout: JointLayout::Nyu36,
    names: &NYU36_NAMES,
    fingers: [
        &[29, 28, 27, 26, 25, 24],
        &[23, 22, 21, 20, 19, 18],
        &[17, 16, 15, 14, 13, 12],
        &[11, 10, 9, 8, 7, 6],
        &[5, 4, 3, 2, 1, 0],
    ],
    palm: &[30, 31, 32, 33, 34, 35],
    dynamics: Some([[23, 21, 19, 18], [17, 15, 13, 12], [11, 9, 7, 6], [5, 3, 1, 0]]),
    // Per finger (pinky 0-5, ring 6-11, middle 12-17, index 18-23, thumb 24-29): KNU3_A (tip),
    // KNU3_B (DIP), KNU2_A, KNU2_B (PIP), KNU1_A, KNU1_B (MCP); the thumb's CMC is TH_KNU1_B,
    // its MCP TH_KNU2_B, its IP TH_KNU3_B. Palm 30-35, PALM_6 = 35 the middle of the wrist.
    canonical: all([35, 29, 27, 25, 24, 23, 21, 19, 18, 17, 15, 13, 12, 11, 9, 7, 6, 5, 3, 1, 0]),
};

const NYU14: HandLayout = HandLayout {
    layout: JointLayout::Nyu14,
    names: &NYU14_NAMES,
    fingers: [&[10, 9, 8], &[7, 6], &[5, 4], &[3, 2], &[1, 0]],
    palm: &[11, 12, 13],
    dynamics: None,
    // Tips, PIPs, the thumb's IP and MCP; the wrist sides and the palm point are NYU's own.
    canonical: some(&[
        (2, 10),
        (3, 9),
        (4, 8),
        (6, 7),
        (8, 6),
        (10, 5),
        (12, 4),
        (14, 3),
        (16, 2),
        (18, 1),
        (20, 0),
    ]),
};

const ICVL16: HandLayout = HandLayout {
    layout: JointLayout::Icvl16,
    names: &ICVL16_NAMES,
    fingers: [&[1, 2, 3], &[4, 5, 6], &[7, 8, 9], &[10, 11, 12], &[13, 14, 15]],
    palm: &[0, 1, 4, 13],
    dynamics: None,
    // Roots are MCPs (the thumb's: its MCP), mids PIPs (the thumb's: its IP); no wrist, no
    // DIPs; the palm joint is ICVL's own (NYU's palm point by name).
    canonical: some(&[
        (2, 1),
        (3, 2),
        (4, 3),
        (5, 4),
        (6, 5),
        (8, 6),
        (9, 7),
        (10, 8),
        (12, 9),
        (13, 10),
        (14, 11),
        (16, 12),
        (17, 13),
        (18, 14),
        (20, 15),
    ]),
};

const MSRA21: HandLayout = HandLayout {
    layout: JointLayout::Msra21,
    names: &MSRA21_NAMES,
    fingers: [&[17, 18, 19, 20], &[1, 2, 3, 4], &[5, 6, 7, 8], &[9, 10, 11, 12], &[13, 14, 15, 16]],
    palm: &[0, 17, 1, 13],
    dynamics: Some([[1, 2, 3, 4], [5, 6, 7, 8], [9, 10, 11, 12], [13, 14, 15, 16]]),
    // Wrist, index, middle, ring, little, thumb (MCP, PIP, DIP, TIP).
    canonical: all([0, 17, 18, 19, 20, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16]),
};

const HANDS21: HandLayout = HandLayout {
    layout: JointLayout::Hands21,
    names: &HANDS21_NAMES,
    fingers: [&[1, 6, 7, 8], &[2, 9, 10, 11], &[3, 12, 13, 14], &[4, 15, 16, 17], &[5, 18, 19, 20]],
    palm: &[0, 1, 2, 5],
    dynamics: Some([[2, 9, 10, 11], [3, 12, 13, 14], [4, 15, 16, 17], [5, 18, 19, 20]]),
    canonical: all([0, 1, 6, 7, 8, 2, 9, 10, 11, 3, 12, 13, 14, 4, 15, 16, 17, 5, 18, 19, 20]),
};

impl JointLayout {
    /// Every layout, in the order the CLI lists them.
    pub const ALL: [JointLayout; 7] = [
        JointLayout::Canonical21,
        JointLayout::Nyu36,
        JointLayout::Nyu14,
        JointLayout::Icvl16,
        JointLayout::Msra21,
        JointLayout::Hands21,
        JointLayout::Union24,
    ];

    /// The name used on the command line and in configs.
    pub fn name(self) -> &'static str {
        match self {
            JointLayout::Canonical21 => "canonical21",
            JointLayout::Nyu36 => "nyu36",
            JointLayout::Nyu14 => "nyu14",
            JointLayout::Icvl16 => "icvl16",
            JointLayout::Msra21 => "msra21",
            JointLayout::Hands21 => "hands21",
            JointLayout::Union24 => "union24",
        }
    }

    /// The layout's structure.
    pub fn hand(self) -> &'static HandLayout {
        match self {
            JointLayout::Canonical21 => &CANONICAL,
            JointLayout::Nyu36 => &NYU36,
            JointLayout::Nyu14 => &NYU14,
            JointLayout::Icvl16 => &ICVL16,
            JointLayout::Msra21 => &MSRA21,
            JointLayout::Hands21 => &HANDS21,
            JointLayout::Union24 => &UNION24,
        }
    }

    /// Joints in the layout.
    pub fn len(self) -> usize {
        self.hand().names.len()
    }

    /// Always false: a layout has joints (for clippy's `len` convention).
    pub fn is_empty(self) -> bool {
        false
    }

    /// For each joint of this layout, its index in labels of layout `from`; `None` if `from`
    /// lacks one of them (see [`JointLayout::partial_selection_from`]): NYU 14 of NYU 36, the
    /// canonical hand or MSRA from NYU 36, HANDS2017 from MSRA, every evaluated layout from
    /// [`JointLayout::Union24`].
    pub fn selection_from(self, from: JointLayout) -> Option<Vec<usize>> {
        self.partial_selection_from(from).into_iter().collect()
    }

    /// Where each joint of this layout is in `from`'s, joint by joint: the joint `from` places
    /// on the same canonical joint, or, for a joint the canonical hand lacks, the joint of the
    /// same name; `None` where `from` has neither (NYU's wrist sides and palm point in the
    /// canonical hand, say). A model of one layout is scored on the joints of another that it
    /// has (the real NYU frames' 11 finger joints of a canonical run).
    pub fn partial_selection_from(self, from: JointLayout) -> Vec<Option<usize>> {
        let (mine, theirs) = (self.hand(), from.hand());
        (0..self.len())
            .map(|j| match mine.canonical.iter().position(|&c| c == Some(j)) {
                Some(c) => theirs.canonical[c],
                None => (0..theirs.len())
                    .find(|&k| theirs.names[k] == mine.names[j] && !theirs.canonical.contains(&Some(k))),
            })
            .collect()
    }
}

impl fmt::Display for JointLayout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for JointLayout {
    type Err = crate::names::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        crate::names::parse_named(s, &Self::ALL, Self::name, "joint layout")
    }
}

impl HandLayout {
    /// Joints in the layout.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// Always false: a layout has joints.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// The joints of `finger`'s local pose (paper section 3.1): its own joints, root to tip,
    /// then (`with_palm`, methods 2+) the palm joints. A finger root that is also a palm joint
    /// appears twice.
    pub fn local_pose(&self, finger: Finger, with_palm: bool) -> Vec<usize> {
        let mut joints = self.fingers[finger as usize].to_vec();
        if with_palm {
            joints.extend_from_slice(self.palm);
        }
        joints
    }

    /// The palm joints of `joints` (labels in this layout).
    pub fn palm_of(&self, joints: &[[f64; 3]]) -> Vec<[f64; 3]> {
        self.palm.iter().map(|&j| joints[j]).collect()
    }

    /// The centroid of the palm joints of `joints` (labels in this layout, camera mm): the crop
    /// centre when the labels are known, near the middle of the palm for every pose.
    pub fn palm_centre(&self, joints: &[[f64; 3]]) -> [f64; 3] {
        let mut c = [0.0; 3];
        for &j in self.palm {
            for k in 0..3 {
                c[k] += joints[j][k] / self.palm.len() as f64;
            }
        }
        c
    }

    /// The canonical hand of `joints` (labels in this layout), where the layout labels all of
    /// it (canonical, NYU 36, MSRA 21): the non-rigid augmentation's kinematic model.
    pub fn canonical_hand(&self, joints: &[[f64; 3]]) -> Option<Joints> {
        let mut out = [[0.0; 3]; JOINT_COUNT];
        for (o, c) in out.iter_mut().zip(self.canonical) {
            *o = joints[c?];
        }
        Some(out)
    }

    /// The finger joint `j` is on (`None`: a palm-only joint).
    pub fn finger_of(&self, j: usize) -> Option<Finger> {
        Finger::ALL.into_iter().find(|f| self.fingers[*f as usize].contains(&j))
    }

    /// Bones for drawing: from the palm's hub (its joint named `palm`, else its first joint) to
    /// every finger's root and along each finger, and from the hub to every other palm joint on
    /// no bone yet.
    pub fn bones(&self) -> Vec<(usize, usize)> {
        let hub = self.palm.iter().copied().find(|&j| self.names[j] == "palm").unwrap_or(self.palm[0]);
        let mut bones = Vec::new();
        for f in self.fingers {
            if f[0] != hub {
                bones.push((hub, f[0]));
            }
            bones.extend(f.windows(2).map(|w| (w[0], w[1])));
        }
        for &p in self.palm {
            if p != hub && !bones.iter().any(|&(a, b)| a == p || b == p) {
                bones.push((hub, p));
            }
        }
        bones
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Skeleton;

    #[test]
    fn a_canonical_hand_has_nyus_eleven_finger_joints() {
        let partial = JointLayout::Nyu14.partial_selection_from(JointLayout::Canonical21);
        // The finger joints are there, the wrist sides and the palm point are not.
        assert!(partial[..11].iter().all(Option::is_some));
        assert_eq!(partial[11..], [None, None, None]);
        // NYU 14's pinky tip is the canonical pinky tip.
        assert_eq!(partial[0], Some(20));
        assert_eq!(JointLayout::Nyu14.selection_from(JointLayout::Canonical21), None);
        assert_eq!(JointLayout::Nyu14.selection_from(JointLayout::Nyu36), Some(NYU14_OF_NYU36.to_vec()));
    }

    #[test]
    fn layouts_are_consistent() {
        for l in JointLayout::ALL {
            let h = l.hand();
            assert_eq!(h.layout, l);
            assert_eq!(l.name().parse::<JointLayout>().unwrap(), l);
            // The canonical map is injective and in range.
            let ids: Vec<usize> = h.canonical.iter().flatten().copied().collect();
            assert!(ids.iter().all(|&i| i < h.len()), "{l}");
            assert!(ids.iter().enumerate().all(|(k, i)| !ids[..k].contains(i)), "{l}: two joints in one");
            // Names are unique.
            assert!((0..h.len()).all(|j| !h.names[..j].contains(&h.names[j])), "{l}");
            assert!(h.palm.len() >= 3, "{l}: the viewpoint needs 3 palm joints");
            // Every joint is on a finger or the palm, and names fit the finger.
            for j in 0..h.len() {
                let on_finger = Finger::ALL.iter().find(|f| h.fingers[**f as usize].contains(&j));
                assert!(on_finger.is_some() || h.palm.contains(&j), "{l}: joint {j} is on nothing");
                if let Some(f) = on_finger {
                    assert!(h.names[j].starts_with(f.name()), "{l}: {} on {}", h.names[j], f.name());
                }
            }
            // The canonical map agrees with the names.
            for (c, i) in h.canonical.iter().enumerate() {
                if let (Some(i), Some(f)) = (i, crate::Skeleton::finger_of(c)) {
                    assert!(h.names[*i].starts_with(f.name()), "{l}: canonical {c} -> {}", h.names[*i]);
                }
            }
            if let Some(d) = h.dynamics {
                for (chain, f) in d.iter().zip(crate::finger_dynamics::DYNAMICS_FINGERS) {
                    let want = f.chain().map(|c| h.canonical[c].unwrap());
                    assert_eq!(*chain, want, "{l}: the dynamics chains are the canonical fingers");
                }
            }
            let bones = h.bones();
            assert!((0..h.len()).all(|j| bones.iter().any(|&(a, b)| a == j || b == j)), "{l}");
        }
        assert_eq!(CANONICAL.names, &Skeleton::names()[..]);
        assert_eq!(CANONICAL.bones(), Skeleton::bones().collect::<Vec<_>>());
        let nyu14_bones =
            [(13, 10), (10, 9), (9, 8), (13, 7), (7, 6), (13, 5), (5, 4), (13, 3), (3, 2), (13, 1), (1, 0)];
        assert_eq!(NYU14.bones()[..11], nyu14_bones);
        assert_eq!(NYU14.bones()[11..], [(13, 11), (13, 12)]);
        assert_eq!(CANONICAL.palm, &Skeleton::PALM[..]);
    }

    #[test]
    fn selections_pick_the_same_joints() {
        let nyu14 = JointLayout::Nyu14.selection_from(JointLayout::Nyu36).unwrap();
        for (i, &j) in nyu14.iter().enumerate() {
            assert_eq!(NYU14_NAMES[i], NYU36_NAMES[j].trim_end_matches("_a"));
        }
        let c = JointLayout::Canonical21.selection_from(JointLayout::Msra21).unwrap();
        for (i, &j) in c.iter().enumerate() {
            let (a, b) = (Skeleton::names()[i], MSRA21_NAMES[j]);
            assert_eq!(a.split('_').next(), b.split('_').next(), "{a} vs {b}");
        }
        assert!(JointLayout::Canonical21.selection_from(JointLayout::Icvl16).is_none());
        // HANDS2017 is MSRA permuted: both ways, names agree.
        for (a, b) in
            [(JointLayout::Hands21, JointLayout::Msra21), (JointLayout::Msra21, JointLayout::Hands21)]
        {
            let pick = a.selection_from(b).unwrap();
            for (i, &j) in pick.iter().enumerate() {
                assert_eq!(a.hand().names[i], b.hand().names[j], "{a} from {b}");
            }
        }
        assert!(JointLayout::Msra21.selection_from(JointLayout::Nyu36).is_some());
        assert!(JointLayout::Nyu36.selection_from(JointLayout::Nyu14).is_none());
        assert!("nyu".parse::<JointLayout>().unwrap_err().to_string().contains("nyu36, nyu14"));
    }

    #[test]
    fn the_union_writes_every_datasets_joints() {
        for wanted in [JointLayout::Nyu14, JointLayout::Icvl16, JointLayout::Msra21, JointLayout::Hands21] {
            let pick = wanted.selection_from(JointLayout::Union24).expect("the union has them");
            for (j, &u) in pick.iter().enumerate() {
                let (a, b) = (wanted.hand().names[j], UNION24_NAMES[u]);
                let same_finger = a.split('_').next() == b.split('_').next();
                assert!(same_finger || (a == "palm" && b == "palm"), "{wanted}: {a} from {b}");
            }
        }
        let nyu = JointLayout::Nyu14.selection_from(JointLayout::Union24).unwrap();
        assert_eq!(nyu[11..], [21, 22, 23], "wrist sides and palm point");
        // ICVL's palm joint is NYU's palm point, by name; its finger roots are the canonical MCPs.
        let icvl = JointLayout::Icvl16.selection_from(JointLayout::Nyu36).unwrap();
        assert_eq!((icvl[0], icvl[4]), (32, 23));
        // The union's first 21 joints are the canonical hand.
        assert_eq!(JointLayout::Canonical21.selection_from(JointLayout::Union24), Some((0..21).collect()));
        // A dataset's own joint is never matched by name to a canonical one: NYU 36 names its
        // wrist middle `wrist`, which is canonical, and MSRA's `wrist` finds it through the map.
        assert_eq!(JointLayout::Msra21.selection_from(JointLayout::Nyu36).unwrap()[0], 35);
        assert!(JointLayout::Union24.selection_from(JointLayout::Msra21).is_none());
    }

    #[test]
    fn the_canonical_palm_centre_is_the_old_one() {
        let j: Joints = std::array::from_fn(|i| [i as f64, 2.0 * i as f64, 500.0]);
        assert_eq!(CANONICAL.palm_centre(&j), crate::palm_centre(&j));
        assert_eq!(CANONICAL.canonical_hand(&j), Some(j));
        assert!(ICVL16.canonical_hand(&[[0.0; 3]; 16]).is_none());
    }
}

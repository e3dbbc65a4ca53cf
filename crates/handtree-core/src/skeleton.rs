//! The canonical 21-joint hand as data: joint names, finger chains, palm joints, bones, the
//! paper's local poses, and the mappings from each dataset's joint layout.
//!
//! Order: wrist, then thumb (CMC, MCP, IP, TIP), index, middle, ring, pinky (MCP, PIP, DIP, TIP).

/// Number of joints of the canonical hand.
pub const JOINT_COUNT: usize = 21;

/// One hand's canonical joints, as 3D points (camera mm unless a function says otherwise).
pub type Joints = [[f64; 3]; JOINT_COUNT];

/// A finger of the hand.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Finger {
    /// The thumb (CMC, MCP, IP, TIP).
    Thumb,
    /// The index finger.
    Index,
    /// The middle finger.
    Middle,
    /// The ring finger.
    Ring,
    /// The little finger.
    Pinky,
}

impl Finger {
    /// All fingers, thumb first.
    pub const ALL: [Finger; 5] = [Finger::Thumb, Finger::Index, Finger::Middle, Finger::Ring, Finger::Pinky];

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        ["thumb", "index", "middle", "ring", "pinky"][self as usize]
    }

    /// The canonical joints of this finger, root (MCP; thumb: CMC) to tip.
    pub fn chain(self) -> [usize; 4] {
        let first = 1 + 4 * self as usize;
        [first, first + 1, first + 2, first + 3]
    }
}

/// The canonical hand: which joint is which, and how they connect.
#[derive(Debug, Clone, Copy)]
pub struct Skeleton;

/// Joint names of the canonical hand.
pub(crate) const NAMES: [&str; JOINT_COUNT] = [
    "wrist",
    "thumb_cmc",
    "thumb_mcp",
    "thumb_ip",
    "thumb_tip",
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
];

impl Skeleton {
    /// The wrist joint.
    pub const WRIST: usize = 0;

    /// The palm joints: wrist, thumb CMC, index MCP, pinky MCP. They span the palm, define its
    /// viewpoint (the palm branch's quaternion) and are added to every local pose. Our choice:
    /// the paper has 4 palm joints (8-joint, 24-d local poses) but does not name them.
    pub const PALM: [usize; 4] = [0, 1, 5, 17];

    /// Joint names, in canonical order.
    pub fn names() -> &'static [&'static str; JOINT_COUNT] {
        &NAMES
    }

    /// The parent of each joint in the kinematic tree (the wrist has none).
    pub fn parent(joint: usize) -> Option<usize> {
        match joint {
            0 => None,
            j if (j - 1) % 4 == 0 => Some(Self::WRIST),
            j => Some(j - 1),
        }
    }

    /// Every bone as (parent, child), wrist outwards.
    pub fn bones() -> impl Iterator<Item = (usize, usize)> {
        (1..JOINT_COUNT).map(|j| (Self::parent(j).unwrap_or(0), j))
    }

    /// The finger a joint belongs to (`None` for the wrist).
    pub fn finger_of(joint: usize) -> Option<Finger> {
        (1..JOINT_COUNT).contains(&joint).then(|| Finger::ALL[(joint - 1) / 4])
    }

    /// The paper's local pose of a finger: its 4 joints then the 4 palm joints (24 values).
    /// A finger root that is also a palm joint appears twice, keeping every local pose 24-d.
    pub fn local_pose(finger: Finger) -> [usize; 8] {
        let c = finger.chain();
        let p = Self::PALM;
        [c[0], c[1], c[2], c[3], p[0], p[1], p[2], p[3]]
    }
}

/// How a dataset's joint layout maps onto the canonical hand.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JointMap {
    /// The layout's name.
    pub name: &'static str,
    /// Joints in the dataset's layout.
    pub source_joints: usize,
    /// For each canonical joint, its index in the dataset's layout (`None`: not labelled there).
    pub canonical: [Option<usize>; JOINT_COUNT],
}

const fn all(ids: [usize; JOINT_COUNT]) -> [Option<usize>; JOINT_COUNT] {
    let mut out = [None; JOINT_COUNT];
    let mut i = 0;
    while i < JOINT_COUNT {
        out[i] = Some(ids[i]);
        i += 1;
    }
    out
}

impl JointMap {
    /// NYU's 36 joints. Per finger (pinky 0-5, ring 6-11, middle 12-17, index 18-23,
    /// thumb 24-29): KNU3_A (tip), KNU3_B (DIP), KNU2_A, KNU2_B (PIP), KNU1_A, KNU1_B (MCP);
    /// palm 30-35 with PALM_6 = 35 the middle of the wrist.
    pub const NYU_36: JointMap = JointMap {
        name: "nyu36",
        source_joints: 36,
        canonical: all([
            35, // wrist
            29, 27, 25, 24, // thumb CMC (TH_KNU1_B), MCP (TH_KNU2_B), IP (TH_KNU3_B), tip
            23, 21, 19, 18, // index
            17, 15, 13, 12, // middle
            11, 9, 7, 6, // ring
            5, 3, 1, 0, // pinky
        ]),
    };

    /// NYU's 14 evaluation joints (see `Dataset::Nyu.eval_joints()`): tips, PIPs, thumb IP and
    /// MCP; the wrist sides and palm point have no canonical counterpart.
    pub const NYU_14: JointMap = JointMap {
        name: "nyu14",
        source_joints: 14,
        canonical: [
            None,
            None,
            Some(10),
            Some(9),
            Some(8),
            None,
            Some(7),
            None,
            Some(6),
            None,
            Some(5),
            None,
            Some(4),
            None,
            Some(3),
            None,
            Some(2),
            None,
            Some(1),
            None,
            Some(0),
        ],
    };

    /// MSRA 2015's 21 joints: wrist, index, middle, ring, little, thumb (MCP, PIP, DIP, TIP).
    pub const MSRA_21: JointMap = JointMap {
        name: "msra21",
        source_joints: 21,
        canonical: all([0, 17, 18, 19, 20, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16]),
    };

    /// HANDS2017's 21 joints: wrist, the five MCPs (thumb's first), then per finger (thumb,
    /// index, middle, ring, pinky) PIP, DIP, TIP; MSRA's joints in another order.
    pub const HANDS17_21: JointMap = JointMap {
        name: "hands17_21",
        source_joints: 21,
        canonical: all([0, 1, 6, 7, 8, 2, 9, 10, 11, 3, 12, 13, 14, 4, 15, 16, 17, 5, 18, 19, 20]),
    };

    /// ICVL's 16 joints: palm, then thumb, index, middle, ring, pinky (root, mid, tip). Roots
    /// map to MCPs (thumb: its MCP), mids to PIPs (thumb: IP); ICVL has no wrist and no DIPs.
    pub const ICVL_16: JointMap = JointMap {
        name: "icvl16",
        source_joints: 16,
        canonical: [
            None,
            None,
            Some(1),
            Some(2),
            Some(3),
            Some(4),
            Some(5),
            None,
            Some(6),
            Some(7),
            Some(8),
            None,
            Some(9),
            Some(10),
            Some(11),
            None,
            Some(12),
            Some(13),
            Some(14),
            None,
            Some(15),
        ],
    };

    /// The identity map of the canonical hand (the synthetic renderer's layout).
    pub const CANONICAL: JointMap = JointMap {
        name: "canonical21",
        source_joints: JOINT_COUNT,
        canonical: all([0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20]),
    };

    /// The canonical joints of one frame in this layout (`None` where not labelled).
    /// Panics if `source.len() != self.source_joints`.
    pub fn to_canonical<T: Copy>(&self, source: &[T]) -> [Option<T>; JOINT_COUNT] {
        assert_eq!(source.len(), self.source_joints, "joint count of {}", self.name);
        self.canonical.map(|i| i.map(|i| source[i]))
    }

    /// Whether every canonical joint is labelled in this layout.
    pub fn is_complete(&self) -> bool {
        self.canonical.iter().all(Option::is_some)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tree_is_well_formed() {
        assert_eq!(Skeleton::bones().count(), 20);
        for f in Finger::ALL {
            let c = f.chain();
            assert_eq!(Skeleton::parent(c[0]), Some(Skeleton::WRIST));
            for w in c.windows(2) {
                assert_eq!(Skeleton::parent(w[1]), Some(w[0]));
            }
            assert!(c.iter().all(|&j| Skeleton::finger_of(j) == Some(f)));
            assert!(Skeleton::names()[c[3]].ends_with("tip"));
            assert!(Skeleton::names()[c[0]].starts_with(f.name()));
        }
        assert_eq!(Skeleton::finger_of(0), None);
    }

    #[test]
    fn maps_are_injective_and_in_range() {
        for m in [
            JointMap::NYU_36,
            JointMap::NYU_14,
            JointMap::MSRA_21,
            JointMap::HANDS17_21,
            JointMap::ICVL_16,
            JointMap::CANONICAL,
        ] {
            let ids: Vec<usize> = m.canonical.iter().flatten().copied().collect();
            assert!(ids.iter().all(|&i| i < m.source_joints), "{}", m.name);
            let mut sorted = ids.clone();
            sorted.sort();
            sorted.dedup();
            assert_eq!(sorted.len(), ids.len(), "{} maps two joints to one", m.name);
        }
        assert!(JointMap::NYU_36.is_complete() && JointMap::MSRA_21.is_complete());
        // NYU's 14 are the 36-joint ids [0,3,6,9,12,15,18,21,24,25,27,30,31,32]; the finger ones
        // must agree with the 36-joint map.
        let nyu14_ids = [0, 3, 6, 9, 12, 15, 18, 21, 24, 25, 27, 30, 31, 32];
        for (c, i) in JointMap::NYU_14.canonical.iter().enumerate() {
            if let Some(i) = i {
                assert_eq!(JointMap::NYU_36.canonical[c], Some(nyu14_ids[*i]), "canonical joint {c}");
            }
        }
    }

    #[test]
    fn local_poses_are_24_d() {
        for f in Finger::ALL {
            let lp = Skeleton::local_pose(f);
            assert_eq!(lp.len() * 3, 24);
            assert_eq!(&lp[..4], &f.chain());
        }
    }
}

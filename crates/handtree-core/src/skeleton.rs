//! The canonical 21-joint hand as data: joint names, finger chains, palm joints, bones and the
//! paper's local poses. Every dataset's joints, and where they sit on this hand, are in
//! `joint_layout`.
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
    fn local_poses_are_24_d() {
        for f in Finger::ALL {
            let lp = Skeleton::local_pose(f);
            assert_eq!(lp.len() * 3, 24);
            assert_eq!(&lp[..4], &f.chain());
        }
    }
}

//! The ML-free core of handtree: cameras, depth images, the canonical hand, datasets' joint
//! layouts, hand centres, cube crops and surface normals.
//!
//! Every step of the data path (see `design.md`) is a module with plain types in and out.
#![deny(missing_docs)]

pub mod atomic_file;
pub mod camera;
pub mod crop;
pub mod dataset;
pub mod dedup;
pub mod depth_image;
pub mod finger_dynamics;
pub mod hand;
pub mod hand_centre;
pub mod hand_tracker;
pub mod joint_layout;
pub mod kinematics;
pub mod names;
pub mod normals;
pub mod palm;
pub mod random;
pub mod rounding;
pub mod skeleton;
pub mod tps;
pub mod upright;

pub use atomic_file::{AtomicBatch, remove_stale_temps, temp_sibling, write_atomic, write_atomic_with};
pub use camera::CameraIntrinsics;
pub use crop::{BadCentre, Crop, CropSpec, CropTransform, cone_background};
pub use dataset::{Dataset, EvalJoint, UnknownDataset};
pub use dedup::remove_redundant;
pub use depth_image::{DepthImage, PixelBox};
pub use finger_dynamics::{DynamicsParams, FingerDynamics, FingerState, hand_dynamics};
pub use hand::{Hand, Mirror};
pub use hand_centre::{
    Candidates, CentreParams, CentreScratch, NoHand, SAME_CANDIDATE_MM, distance, estimate_centre,
    estimate_centre_with, hand_candidates_with, scene_places_with,
};
pub use hand_tracker::{HandTracker, Located, Offered, TrackerParams};
pub use joint_layout::{HandLayout, JointLayout};
pub use kinematics::{HandFrame, Kinematics};
pub use names::{UnknownName, parse_named};
pub use normals::{depth_slope, surface_normals};
pub use palm::{Palm, PalmTemplate, palm_centre, palm_of};
pub use random::Rng;
pub use skeleton::{Finger, JOINT_COUNT, Joints, Skeleton};
pub use tps::{Points, ThinPlateSpline};
pub use upright::CropRoll;

//! Static transforms (`/tf_static`) and the lookups through their chains.

use spatial::{Pose, Timestamp};

use super::McapDataset;
use super::scan_bag::Bag;
use crate::topics::vehicle_from_base_link;

#[derive(Debug, Clone)]
pub(super) struct StaticTf {
    pub(super) stamp: Timestamp,
    pub(super) parent: String,
    pub(super) child: String,
    pub(super) parent_from_child: Pose,
}

pub(super) fn frame_id_eq(a: &str, b: &str) -> bool {
    a.trim_start_matches('/') == b.trim_start_matches('/')
}

impl McapDataset {
    /// `vehicle_from_lidar` (SSIL vehicle axes) from the static transforms
    /// `base_frame → … → lidar_frame`.
    pub(super) fn extrinsic(&self, bag: &Bag, lidar_frame: &str, t: Timestamp) -> Option<Pose> {
        static_chain(&bag.static_tf, &self.config.base_frame, lidar_frame, t)
            .map(|base_from_lidar| vehicle_from_base_link() * base_from_lidar)
    }

    /// `parent_from_child` through the chain of static transforms of a scene (the latest of
    /// each edge), `None` when `child` does not lead to `parent`.
    #[must_use]
    pub fn static_transform(&self, scene: usize, parent: &str, child: &str) -> Option<Pose> {
        let bag = self.bags.scene(scene).ok()?;
        static_chain(&bag.static_tf, parent, child, Timestamp(i64::MAX))
    }
}

/// How many edges a static transform chain may have (a guard against cycles).
const MAX_CHAIN: usize = 64;

/// `parent_from_child` through the static edges: for each edge the latest one stamped at or
/// before `t`, else the earliest.
fn static_chain(edges: &[StaticTf], parent: &str, child: &str, t: Timestamp) -> Option<Pose> {
    let mut current = child;
    let mut parent_from_child = Pose::identity();
    for _ in 0..MAX_CHAIN {
        if frame_id_eq(current, parent) {
            return Some(parent_from_child);
        }
        let mut best: Option<&StaticTf> = None;
        let mut earliest: Option<&StaticTf> = None;
        for s in edges.iter().filter(|s| frame_id_eq(&s.child, current)) {
            if earliest.is_none_or(|e| s.stamp < e.stamp) {
                earliest = Some(s);
            }
            if s.stamp <= t && best.is_none_or(|b| s.stamp >= b.stamp) {
                best = Some(s);
            }
        }
        let edge = best.or(earliest)?;
        parent_from_child = edge.parent_from_child * parent_from_child;
        current = &edge.parent;
    }
    None
}

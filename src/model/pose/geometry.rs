//! Layer sizes of the pose network for a given input size, shared by the loader (feature
//! length), the CPU reference and the GPU schedule.

use crate::error::Result;
use crate::layers::{quadrant_pool_layout, Activation, Conv2dSpec, PoolSpec, Shape3};

/// Paper Table 1.
pub const GAP: PoolSpec = PoolSpec::new(4, 4, 2);
pub const CONV1: Conv2dSpec = Conv2dSpec::new(9, 2, 4, 1, Activation::Relu);
pub const POOL1: PoolSpec = PoolSpec::new(4, 4, 2);
pub const CONV2: Conv2dSpec = Conv2dSpec::new(3, 2, 1, 1, Activation::Relu);
pub const POOL2: PoolSpec = PoolSpec::new(2, 2, 1);
pub const CONV1_CHANNELS: usize = 64;
pub const CONV2_CHANNELS: usize = 20;
pub const SPATIAL_KERNEL: usize = 7;

/// Sizes inside one branch, and where its features go in the concatenated vector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BranchGeometry {
    /// Pooled quadrant (2 x gh x gw) and its offset in the quadrant-pool buffer.
    pub gap: Shape3,
    pub gap_offset: usize,
    pub conv1: Shape3,
    pub pool1: Shape3,
    pub conv2: Shape3,
    pub pool2: Shape3,
    /// Offset of Vec(FE1) in the feature vector; Vec(FE2) follows it.
    pub feature_offset: usize,
}

impl BranchGeometry {
    pub fn feature_len(&self) -> usize {
        self.pool1.len() + self.pool2.len()
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct PoseGeometry {
    pub height: usize,
    pub width: usize,
    pub branches: [BranchGeometry; 4],
    pub gap_len: usize,
    pub feature_len: usize,
}

impl PoseGeometry {
    pub fn new(height: usize, width: usize) -> Result<Self> {
        let layout = quadrant_pool_layout(height, width, &GAP)?;
        let mut branches = Vec::with_capacity(4);
        let mut offset = 0;
        for (gap, gap_offset) in layout {
            let conv1 = Shape3::new(CONV1_CHANNELS, CONV1.out_size(gap.h)?, CONV1.out_size(gap.w)?);
            let pool1 = Shape3::new(CONV1_CHANNELS, POOL1.out_size(conv1.h)?, POOL1.out_size(conv1.w)?);
            let conv2 = Shape3::new(CONV2_CHANNELS, CONV2.out_size(pool1.h)?, CONV2.out_size(pool1.w)?);
            let pool2 = Shape3::new(CONV2_CHANNELS, POOL2.out_size(conv2.h)?, POOL2.out_size(conv2.w)?);
            let b = BranchGeometry { gap, gap_offset, conv1, pool1, conv2, pool2, feature_offset: offset };
            offset += b.feature_len();
            branches.push(b);
        }
        let gap_len = layout.iter().map(|(s, _)| s.len()).sum();
        Ok(PoseGeometry {
            height,
            width,
            branches: branches.try_into().expect("four quadrants"),
            gap_len,
            feature_len: offset,
        })
    }
}

//! The per-frame part every weight-free flow shares: the grey binomial pyramid and the
//! gradients of the levels its solver visits.

use crate::cpu::{self, Tensor};
use crate::error::{Error, Result};

/// The per-frame part: grey pyramid (0..255) and the gradient of every level the solver
/// visits (None below `finest_level`).
#[derive(Debug, Clone)]
pub struct FramePyramid {
    pub levels: Vec<Tensor>,
    pub gradients: Vec<Option<Tensor>>,
}

/// (height, width) of each pyramid level, finest first: levels until the short side would
/// drop below `min_size`, at most `max_levels`, and more than `finest_level` of them.
pub fn pyramid_sizes(
    height: usize,
    width: usize,
    min_size: usize,
    max_levels: usize,
    finest_level: usize,
    flow: &str,
) -> Result<Vec<(usize, usize)>> {
    if height < min_size || width < min_size {
        return Err(Error::Invalid(format!(
            "image {width}x{height} is smaller than the {flow} flow's minimum size {min_size}"
        )));
    }
    let mut sizes = vec![(height, width)];
    while sizes.len() < max_levels {
        let (h, w) = *sizes.last().expect("non-empty");
        let next = (cpu::pyramid_down_size(h), cpu::pyramid_down_size(w));
        if next.0.min(next.1) < min_size {
            break;
        }
        sizes.push(next);
    }
    if sizes.len() <= finest_level {
        return Err(Error::Invalid(format!(
            "finest_level {finest_level} but a {width}x{height} image has only {} pyramid levels for the {flow} flow",
            sizes.len()
        )));
    }
    Ok(sizes)
}

/// `levels` pyramid levels of `grey` and the gradients of levels `finest_level` and up.
pub fn frame_pyramid_cpu(grey: &Tensor, levels: usize, finest_level: usize) -> Result<FramePyramid> {
    cpu::on_worker(|| {
        let mut pyramid = vec![grey.clone()];
        for _ in 1..levels {
            let next = cpu::pyramid_down(pyramid.last().expect("non-empty"));
            pyramid.push(next);
        }
        let gradients = pyramid
            .iter()
            .enumerate()
            .map(|(l, level)| (l >= finest_level).then(|| cpu::image_gradient(level)).transpose())
            .collect::<Result<Vec<_>>>()?;
        Ok(FramePyramid { levels: pyramid, gradients })
    })
}

//! The CPU backend's fast paths (im2col + GEMM convolution, blocked dot-product linear)
//! against the definitions written as plain loops, on random inputs of awkward sizes.

mod common;

use common::{assert_close, Rng};
use deepavo::cpu::{self, ConvWeights, LinearWeights, Tensor};
use deepavo::layers::{Activation, Conv2dSpec, Shape3};

/// The convolution's definition: zero padding, bias, activation.
fn conv2d_direct(x: &Tensor, w: &ConvWeights, spec: &Conv2dSpec) -> Vec<f32> {
    let (oh, ow) = (spec.out_size(x.shape.h).unwrap(), spec.out_size(x.shape.w).unwrap());
    let mut out = Vec::with_capacity(w.out_channels * oh * ow);
    for o in 0..w.out_channels {
        for oy in 0..oh {
            for ox in 0..ow {
                let mut acc = 0.0f64;
                for i in 0..w.in_channels {
                    for ky in 0..w.kernel {
                        for kx in 0..w.kernel {
                            let iy = (oy * spec.stride + ky * spec.dilation) as isize - spec.pad as isize;
                            let ix = (ox * spec.stride + kx * spec.dilation) as isize - spec.pad as isize;
                            if iy >= 0 && ix >= 0 && (iy as usize) < x.shape.h && (ix as usize) < x.shape.w {
                                acc += x.at(i, iy as usize, ix as usize) as f64 * w.at(o, i, ky, kx) as f64;
                            }
                        }
                    }
                }
                out.push(spec.activation.apply((acc + w.bias[o] as f64) as f32));
            }
        }
    }
    out
}

#[test]
fn gemm_conv2d_matches_the_direct_definition() {
    let mut rng = Rng::new(31);
    // (ic, h, w, oc, k, stride, pad, dilation): the pose convs, PWC-like layers, 1x1,
    // dilated, and sizes that leave partial column blocks.
    for (n, &(ic, h, w, oc, k, s, p, d)) in [
        (2, 47, 154, 64, 9, 2, 4, 1),
        (64, 7, 20, 20, 3, 2, 1, 1),
        (37, 13, 29, 11, 3, 1, 1, 1),
        (5, 31, 17, 3, 3, 1, 4, 4),
        (3, 9, 1001, 2, 1, 1, 0, 1),
        (7, 23, 19, 9, 5, 3, 2, 2),
        (1, 1, 1, 1, 1, 1, 0, 1),
    ]
    .iter()
    .enumerate()
    {
        let x = rng.tensor(Shape3::new(ic, h, w), -1.0, 1.0);
        let wts = rng.conv(oc, ic, k, 1.0);
        let act = [Activation::None, Activation::Relu, Activation::LeakyRelu(0.1)][n % 3];
        let spec = Conv2dSpec::new(k, s, p, d, act);
        let got = cpu::conv2d(&x, &wts, &spec).unwrap();
        assert_close(&format!("gemm conv case {n}"), &got.data, &conv2d_direct(&x, &wts, &spec), 1e-5, 1e-5);
    }
}

#[test]
fn blocked_linear_matches_the_definition() {
    let mut rng = Rng::new(32);
    for (n, &(i, o)) in [(37280, 5), (12001, 257), (7, 3), (1, 1), (8, 16)].iter().enumerate() {
        let x = rng.vec(i, -1.0, 1.0);
        let w: LinearWeights = rng.linear(o, i, 1.0);
        let want: Vec<f32> = (0..o)
            .map(|r| {
                let dot: f64 = (0..i).map(|c| w.weight[r * i + c] as f64 * x[c] as f64).sum();
                (dot + w.bias[r] as f64).max(0.0) as f32
            })
            .collect();
        let got = cpu::linear(&x, &w, Activation::Relu).unwrap();
        assert_close(&format!("linear case {n} ({i} -> {o})"), &got, &want, 1e-5, 1e-5);
    }
}

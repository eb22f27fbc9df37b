//! The CPU backend's fast paths (im2col + GEMM convolution, blocked dot-product linear,
//! row-wise pooling) against the definitions written as plain loops, on random inputs of
//! awkward sizes.

mod common;

use common::{assert_close, Rng};
use deepavo::cpu::{self, ConvWeights, LinearWeights, Tensor};
use deepavo::layers::{Activation, Conv2dSpec, PoolSpec, Shape3};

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

/// The median filter's definition: rank n/2 of the clamped (2r+1)^2 window in total order.
fn median_direct(x: &Tensor, r: usize) -> Vec<f32> {
    let Shape3 { c, h, w } = x.shape;
    let mut out = Vec::with_capacity(c * h * w);
    for ch in 0..c {
        for y in 0..h {
            for xx in 0..w {
                let mut vals = Vec::new();
                for dy in -(r as isize)..=r as isize {
                    for dx in -(r as isize)..=r as isize {
                        let yy = (y as isize + dy).clamp(0, h as isize - 1) as usize;
                        let xc = (xx as isize + dx).clamp(0, w as isize - 1) as usize;
                        vals.push(x.at(ch, yy, xc));
                    }
                }
                vals.sort_by(f32::total_cmp);
                out.push(vals[vals.len() / 2]);
            }
        }
    }
    out
}

#[test]
fn median_network_matches_the_sorted_window() {
    let mut rng = Rng::new(41);
    // Widths below, at and well above the 32 pixels the network takes side by side, so
    // that edge blocks, interior blocks and their seams are all checked.
    for (r, (c, h, w)) in [
        (2, (2, 13, 29)),
        (1, (2, 7, 5)),
        (2, (1, 3, 2)),
        (0, (2, 4, 9)),
        (2, (2, 40, 17)),
        (2, (2, 9, 71)),
        (1, (1, 5, 100)),
        (2, (1, 4, 36)),
    ] {
        let mut x = rng.tensor(Shape3::new(c, h, w), -8.0, 8.0);
        // Ties and repeated values, as a flow field has them.
        for v in x.data.iter_mut().step_by(3) {
            *v = (*v * 0.5).round();
        }
        let got = cpu::median_filter(&x, r).unwrap();
        assert_eq!(got.data, median_direct(&x, r), "r{r} {c}x{h}x{w}");
    }
    // A NaN takes the total-order path.
    let mut x = rng.tensor(Shape3::new(1, 6, 11), -1.0, 1.0);
    x.data[17] = f32::NAN;
    let got = cpu::median_filter(&x, 2).unwrap();
    let want = median_direct(&x, 2);
    assert!(got.data.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits()));
}

/// The search's definition: every offset's zero-mean SAD summed in patch order, the
/// lowest kept (ties: the shorter offset, then the first in row-major order).
fn flow_search_direct(i0: &Tensor, i1: &Tensor, flow: &Tensor, radius: usize, patch: usize) -> Vec<f32> {
    let Shape3 { h, w, .. } = i0.shape;
    let clampi = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
    let bilinear = |sx: f32, sy: f32| {
        let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let (ax, ay) = (sx - sx.floor(), sy - sy.floor());
        (1.0 - ay) * ((1.0 - ax) * i1.at(0, y0, x0) + ax * i1.at(0, y0, x1))
            + ay * ((1.0 - ax) * i1.at(0, y1, x0) + ax * i1.at(0, y1, x1))
    };
    let (r, p) = (radius as isize, patch as isize);
    let area = ((2 * p + 1) * (2 * p + 1)) as f32;
    let mut out = flow.data.clone();
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (flow.at(0, y, x), flow.at(1, y, x));
            let at0 = |qy: isize, qx: isize| i0.at(0, clampi(y as isize + qy, h), clampi(x as isize + qx, w));
            let at1 = |gy: isize, gx: isize| {
                let sy = ((y as isize + gy) as f32 + v).clamp(0.0, (h - 1) as f32);
                let sx = ((x as isize + gx) as f32 + u).clamp(0.0, (w - 1) as f32);
                bilinear(sx, sy)
            };
            let mut mean0 = 0.0f32;
            for qy in -p..=p {
                for qx in -p..=p {
                    mean0 += at0(qy, qx);
                }
            }
            mean0 /= area;
            let mut best = (f32::INFINITY, 0isize, 0isize);
            for dy in -r..=r {
                for dx in -r..=r {
                    let mut mean1 = 0.0f32;
                    for qy in -p..=p {
                        for qx in -p..=p {
                            mean1 += at1(dy + qy, dx + qx);
                        }
                    }
                    mean1 /= area;
                    let mut cost = 0.0f32;
                    for qy in -p..=p {
                        for qx in -p..=p {
                            cost += ((at0(qy, qx) - mean0) - (at1(dy + qy, dx + qx) - mean1)).abs();
                        }
                    }
                    let shorter = dx * dx + dy * dy < best.1 * best.1 + best.2 * best.2;
                    if cost < best.0 || (cost == best.0 && shorter) {
                        best = (cost, dx, dy);
                    }
                }
            }
            out[y * w + x] = u + best.1 as f32;
            out[h * w + y * w + x] = v + best.2 as f32;
        }
    }
    out
}

#[test]
fn flow_search_matches_its_definition_exactly() {
    let mut rng = Rng::new(43);
    for (radius, patch, (h, w)) in [(4, 2, (23, 41)), (1, 1, (9, 6)), (6, 2, (11, 19)), (3, 1, (17, 15))] {
        let i0 = rng.tensor(Shape3::new(1, h, w), 0.0, 255.0);
        let i1 = rng.tensor(Shape3::new(1, h, w), 0.0, 255.0);
        let flow = rng.tensor(Shape3::new(2, h, w), -4.0, 4.0);
        let got = cpu::flow_search(&i0, &i1, &flow, 1, radius, patch).unwrap();
        assert_eq!(got.data, flow_search_direct(&i0, &i1, &flow, radius, patch), "r{radius} p{patch} {h}x{w}");
    }
}

/// The stride-2 search on the coarser grid is the full search from that grid's flow
/// upsampled, at every second pixel of every second row, halved: bit for bit, on odd and
/// even sizes and flows reaching past the sides.
#[test]
fn the_strided_flow_search_is_the_full_search_at_its_pixels() {
    let mut rng = Rng::new(47);
    for (radius, patch, (h, w)) in [(3, 1, (23, 41)), (5, 1, (12, 9)), (2, 2, (1, 7)), (6, 2, (30, 17))] {
        let i0 = rng.tensor(Shape3::new(1, h, w), 0.0, 255.0);
        let i1 = rng.tensor(Shape3::new(1, h, w), 0.0, 255.0);
        let (gh, gw) = (h.div_ceil(2), w.div_ceil(2));
        let coarse = rng.tensor(Shape3::new(2, gh, gw), -3.0, 3.0);
        let full =
            cpu::flow_search(&i0, &i1, &cpu::flow_upsample(&coarse, h, w, 2.0).unwrap(), 1, radius, patch).unwrap();
        let strided = cpu::flow_search(&i0, &i1, &coarse, 2, radius, patch).unwrap();
        assert_eq!(strided.shape, coarse.shape);
        for c in 0..2 {
            for y in 0..gh {
                for x in 0..gw {
                    assert_eq!(
                        strided.at(c, y, x).to_bits(),
                        (full.at(c, 2 * y, 2 * x) / 2.0).to_bits(),
                        "r{radius} p{patch} {h}x{w}: channel {c} at grid ({x}, {y})"
                    );
                }
            }
        }
        let moved = strided.data.iter().zip(&coarse.data).filter(|(s, c)| (*s - *c).abs() > 0.25).count();
        assert!(moved > 0, "r{radius} p{patch} {h}x{w}: the case should move some pixels");
    }
}

#[test]
fn flow_search_rejects_a_stride_or_flow_it_does_not_take() {
    let i0 = Tensor::zeros(Shape3::new(1, 9, 12));
    let coarse = Tensor::zeros(Shape3::new(2, 5, 6));
    let err = cpu::flow_search(&i0, &i0, &coarse, 3, 2, 1).unwrap_err().to_string();
    assert!(err.contains("stride 3"), "{err}");
    let err = cpu::flow_search(&i0, &i0, &coarse, 1, 2, 1).unwrap_err().to_string();
    assert!(err.contains("flow is 2x5x6, expected 2x9x12"), "{err}");
    let full = Tensor::zeros(Shape3::new(2, 9, 12));
    let err = cpu::flow_search(&i0, &i0, &full, 2, 2, 1).unwrap_err().to_string();
    assert!(err.contains("flow is 2x9x12, expected 2x5x6") && err.contains("stride 2"), "{err}");
    assert!(cpu::flow_search(&i0, &i0, &coarse, 2, 2, 1).is_ok());
}

/// Average pooling's definition (count_include_pad: every window divides by kernel²), and
/// the quadrant split followed by it.
fn avg_pool_direct(x: &Tensor, r0: usize, c0: usize, rows: usize, cols: usize, spec: &PoolSpec) -> Vec<f32> {
    let (oh, ow) = (spec.out_size(rows).unwrap(), spec.out_size(cols).unwrap());
    let mut out = Vec::new();
    for c in 0..x.shape.c {
        for oy in 0..oh {
            for ox in 0..ow {
                let mut sum = 0.0f64;
                for ky in 0..spec.kernel {
                    for kx in 0..spec.kernel {
                        let y = (oy * spec.stride + ky) as isize - spec.pad as isize;
                        let xx = (ox * spec.stride + kx) as isize - spec.pad as isize;
                        if y >= 0 && xx >= 0 && (y as usize) < rows && (xx as usize) < cols {
                            sum += x.at(c, r0 + y as usize, c0 + xx as usize) as f64;
                        }
                    }
                }
                out.push((sum / (spec.kernel * spec.kernel) as f64) as f32);
            }
        }
    }
    out
}

#[test]
fn avg_pool_and_quadrant_pool_match_the_definition() {
    let mut rng = Rng::new(23);
    // (c, h, w, kernel, stride, pad): the pose network's pools and awkward others.
    for &(c, h, w, k, s, p) in &[
        (2, 185, 613, 4, 4, 2),
        (64, 24, 77, 4, 4, 2),
        (20, 3, 10, 2, 2, 1),
        (3, 17, 13, 3, 2, 1),
        (5, 9, 11, 2, 1, 0),
    ] {
        let spec = PoolSpec::new(k, s, p);
        let x = rng.tensor(Shape3::new(c, h, w), -1.0, 1.0);
        let got = cpu::avg_pool2d(&x, &spec).unwrap();
        assert_close(
            &format!("avg_pool2d {c}x{h}x{w} k{k} s{s} p{p}"),
            &got.data,
            &avg_pool_direct(&x, 0, 0, h, w, &spec),
            1e-6,
            1e-5,
        );
    }
    let flow = rng.tensor(Shape3::new(2, 37, 51), -5.0, 5.0);
    let spec = PoolSpec::new(4, 4, 2);
    let got = cpu::quadrant_pool(&flow, &spec).unwrap();
    for (q, &(r0, c0, rows, cols)) in deepavo::layers::quadrants(37, 51).iter().enumerate() {
        assert_close(
            &format!("quadrant {q}"),
            &got[q].data,
            &avg_pool_direct(&flow, r0, c0, rows, cols, &spec),
            1e-6,
            1e-5,
        );
    }
}

/// TV-L1's primal step by its definition, pixel by pixel: thresholding of the linearised
/// data term, then u = v + theta div p (backward differences, p = 0 outside and across the
/// last column and row).
fn tvl1_update_u_direct(state: &Tensor, dual: &Tensor, flow: &Tensor, lambda: f32, theta: f32) -> Vec<f32> {
    let (h, w) = (flow.shape.h, flow.shape.w);
    let lt = lambda * theta;
    let mut out = flow.data.clone();
    for y in 0..h {
        for x in 0..w {
            let (gx, gy, g2, rho_c) = (state.at(0, y, x), state.at(1, y, x), state.at(2, y, x), state.at(3, y, x));
            let (mut u, mut v) = (flow.at(0, y, x), flow.at(1, y, x));
            let rho = rho_c + gx * u + gy * v;
            if rho < -lt * g2 {
                u += lt * gx;
                v += lt * gy;
            } else if rho > lt * g2 {
                u -= lt * gx;
                v -= lt * gy;
            } else if g2 > 1e-10 {
                u -= rho * gx / g2;
                v -= rho * gy / g2;
            }
            let div = |cx: usize, cy: usize| {
                let px_here = if x == w - 1 { 0.0 } else { dual.at(cx, y, x) };
                let px_left = if x > 0 { dual.at(cx, y, x - 1) } else { 0.0 };
                let py_here = if y == h - 1 { 0.0 } else { dual.at(cy, y, x) };
                let py_above = if y > 0 { dual.at(cy, y - 1, x) } else { 0.0 };
                (px_here - px_left) + (py_here - py_above)
            };
            out[y * w + x] = u + theta * div(0, 1);
            out[h * w + y * w + x] = v + theta * div(2, 3);
        }
    }
    out
}

/// TV-L1's dual step by its definition: forward differences (0 across the last column and
/// row), p = (p + k grad) / (1 + k |grad|).
fn tvl1_update_p_direct(flow: &Tensor, dual: &Tensor, tau: f32, theta: f32) -> Vec<f32> {
    let (h, w) = (flow.shape.h, flow.shape.w);
    let k = tau / theta;
    let mut out = dual.data.clone();
    for ch in 0..2 {
        for y in 0..h {
            for x in 0..w {
                let here = flow.at(ch, y, x);
                let dx = if x + 1 < w { flow.at(ch, y, x + 1) - here } else { 0.0 };
                let dy = if y + 1 < h { flow.at(ch, y + 1, x) - here } else { 0.0 };
                let denom = 1.0 + k * (dx * dx + dy * dy).sqrt();
                let (ix, iy) = (((2 * ch) * h + y) * w + x, ((2 * ch + 1) * h + y) * w + x);
                out[ix] = (dual.data[ix] + k * dx) / denom;
                out[iy] = (dual.data[iy] + k * dy) / denom;
            }
        }
    }
    out
}

#[test]
fn tvl1_steps_match_their_definitions_bit_for_bit() {
    let mut rng = Rng::new(77);
    for (h, w) in [(1, 1), (1, 2), (2, 1), (3, 2), (5, 3), (9, 40), (17, 33)] {
        let mut state = rng.tensor(Shape3::new(4, h, w), -2.0, 2.0);
        // |grad|^2 as the warp makes it, and some flat pixels (g2 = 0) for the last branch.
        for i in 0..h * w {
            let (gx, gy) = (state.data[i], state.data[h * w + i]);
            state.data[2 * h * w + i] = if i % 7 == 3 { 0.0 } else { gx * gx + gy * gy };
            if i % 7 == 3 {
                state.data[i] = 0.0;
                state.data[h * w + i] = 0.0;
            }
        }
        let dual = rng.tensor(Shape3::new(4, h, w), -0.5, 0.5);
        let flow = rng.tensor(Shape3::new(2, h, w), -3.0, 3.0);
        let mut got = flow.clone();
        cpu::tvl1_update_u(&state, &dual, &mut got, 0.15, 0.3);
        let want = tvl1_update_u_direct(&state, &dual, &flow, 0.15, 0.3);
        assert!(got.data.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits()), "tvl1_update_u {h}x{w}");
        let mut got = dual.clone();
        cpu::tvl1_update_p(&flow, &mut got, 0.25, 0.3);
        let want = tvl1_update_p_direct(&flow, &dual, 0.25, 0.3);
        assert!(got.data.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits()), "tvl1_update_p {h}x{w}");
    }
}

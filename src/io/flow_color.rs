//! Flow visualisation with the standard Middlebury colour wheel (Baker et al. 2011; the
//! 55-colour RY-YG-GC-CB-BM-MR wheel of `flowToColor`): hue = direction, saturation =
//! magnitude / max_magnitude (the stated scale), unknown pixels black.

use super::flo::FlowField;

fn wheel() -> Vec<[f32; 3]> {
    let (ry, yg, gc, cb, bm, mr) = (15, 6, 4, 11, 13, 6);
    let mut w = Vec::with_capacity(55);
    for i in 0..ry {
        w.push([255.0, 255.0 * i as f32 / ry as f32, 0.0]);
    }
    for i in 0..yg {
        w.push([255.0 - 255.0 * i as f32 / yg as f32, 255.0, 0.0]);
    }
    for i in 0..gc {
        w.push([0.0, 255.0, 255.0 * i as f32 / gc as f32]);
    }
    for i in 0..cb {
        w.push([0.0, 255.0 - 255.0 * i as f32 / cb as f32, 255.0]);
    }
    for i in 0..bm {
        w.push([255.0 * i as f32 / bm as f32, 0.0, 255.0]);
    }
    for i in 0..mr {
        w.push([255.0, 0.0, 255.0 - 255.0 * i as f32 / mr as f32]);
    }
    w
}

/// The colour of one displacement (u, v) at `scale` px for full saturation (beyond it the
/// colour darkens, as `flowToColor` does).
pub fn flow_colour(u: f32, v: f32, scale: f32, wheel: &[[f32; 3]]) -> [u8; 3] {
    let ncols = wheel.len() as f32;
    let (fu, fv) = (u / scale, v / scale);
    let rad = fu.hypot(fv);
    let a = (-fv).atan2(-fu) / std::f32::consts::PI;
    let fk = (a + 1.0) / 2.0 * (ncols - 1.0);
    let k0 = fk.floor() as usize % wheel.len();
    let k1 = (k0 + 1) % wheel.len();
    let f = fk - fk.floor();
    let mut out = [0u8; 3];
    for (c, o) in out.iter_mut().enumerate() {
        let col = ((1.0 - f) * wheel[k0][c] + f * wheel[k1][c]) / 255.0;
        let col = if rad <= 1.0 { 1.0 - rad * (1.0 - col) } else { col * 0.75 };
        *o = (255.0 * col).round().clamp(0.0, 255.0) as u8;
    }
    out
}

/// The 55 colours of the Middlebury wheel, for `flow_colour`.
pub fn colour_wheel() -> Vec<[f32; 3]> {
    wheel()
}

/// RGB8 pixels of the flow; `max_magnitude` None = the largest known magnitude.
/// Returns the pixels and the magnitude scale used (px for full saturation).
pub fn flow_to_rgb(field: &FlowField, max_magnitude: Option<f32>) -> (Vec<u8>, f32) {
    let (w, h) = (field.width(), field.height());
    let n = w * h;
    let (u, v) = (&field.flow.data[..n], &field.flow.data[n..]);
    let scale = max_magnitude
        .unwrap_or_else(|| (0..n).filter(|&i| field.valid[i]).map(|i| u[i].hypot(v[i])).fold(0.0f32, f32::max));
    let scale = if scale > 0.0 { scale } else { 1.0 };
    let wheel = wheel();
    let mut out = vec![0u8; n * 3];
    for i in 0..n {
        if field.valid[i] {
            out[i * 3..][..3].copy_from_slice(&flow_colour(u[i], v[i], scale, &wheel));
        }
    }
    (out, scale)
}

//! Where the CPU backend's default flow spends its time: each stage of `dis_flow_cpu` timed
//! on its own, level by level, on a synthetic driving pair (seed 9100, pair 200, about
//! 17 m/s). Prints the median of each stage over the runs and its share of the pair.
//! Run: `cargo bench --bench flow_stages [-- WxH [RUNS] [key=value ...]]` (default 614x186,
//! 21 runs, `DisConfig::default()`; each key=value changes one parameter, as `deepavo flow
//! --set` does).

use deepavo::cpu::{self, PatchInit, Tensor};
use deepavo::flow::dis::{search_start, DisConfig};
use deepavo::flow::{grey_from_pixels, FlowConfig};
use deepavo::synth::{Sequence, SynthConfig};
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Times `f` `runs` times (after one warm-up) and returns its median in ms and its output.
fn time<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut out = f();
    let mut times = Vec::with_capacity(runs);
    for _ in 0..runs {
        let t = Instant::now();
        out = f();
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    (median(times), out)
}

fn main() {
    // As the `deepavo` command does: freed buffers are reused, not faulted in again.
    deepavo::cpu::retain_freed_memory();
    let all: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let (sets, args): (Vec<String>, Vec<String>) = all.into_iter().partition(|a| a.contains('='));
    let (width, height) = args
        .first()
        .and_then(|s| s.split_once('x'))
        .map(|(w, h)| (w.parse().expect("width"), h.parse().expect("height")))
        .unwrap_or((614, 186));
    let runs: usize = args.get(1).map(|s| s.parse().expect("runs")).unwrap_or(21);
    let synth = SynthConfig { frames: 202, seed: 9100, width, height, ..SynthConfig::default() };
    let sequence = Sequence::new(&synth, 0).expect("sequence");
    let grey = |i: usize| {
        let f = sequence.render_frame(i).expect("frame");
        grey_from_pixels(&f.rgb, f.width, f.height, 3).expect("grey")
    };
    let (g0, g1) = (grey(200), grey(201));
    // The default setting with the command line's key=value changes.
    let c = DisConfig::from_spec(&format!("{} {}", DisConfig::default().to_spec(), sets.join(" ")))
        .expect("flow parameters");
    let flow_config = FlowConfig::Dis(c.clone());
    let mut rows: Vec<(String, f64)> = Vec::new();
    let (t, f0) = time(runs, || flow_config.frame_pyramid_cpu(&g0).unwrap());
    rows.push(("frame part (pyramid, gradients), x2".into(), 2.0 * t));
    let f1 = flow_config.frame_pyramid_cpu(&g1).unwrap();
    let (total, whole) = time(runs, || flow_config.flow_cpu(&f0, &f1).unwrap());

    // The same schedule as dis_flow_cpu, each call timed (on the rayon worker as there).
    cpu::on_worker(|| {
        let w8 = c.refine_weights();
        let n = f0.levels.len();
        let mut flow: Option<Tensor> = None;
        for l in (c.finest_level..n).rev() {
            let (i0, i1) = (&f0.levels[l], &f1.levels[l]);
            let (h, w) = (i0.shape.h, i0.shape.w);
            let (d0, d1) = (f0.gradients[l].as_ref().unwrap(), f1.gradients[l].as_ref().unwrap());
            let tag = |s: &str| format!("level {l} ({w}x{h}) {s}");
            let searched;
            let init = if c.searches_level(l, n) {
                let stride = c.search_stride_at(l);
                let start = search_start(flow.as_ref(), h, w, stride).unwrap();
                let (t, s) = time(runs, || {
                    cpu::flow_search(i0, i1, &start, stride, c.search_radius_at(l), c.search_patch).unwrap()
                });
                rows.push((tag(&format!("discrete search, stride {stride}")), t));
                let (t, s) = time(runs, || cpu::median_filter(&s, c.median_radius_at(l)).unwrap());
                rows.push((tag("median"), t));
                searched = s;
                PatchInit { flow: Some(&searched), factor: stride as f32 }
            } else {
                PatchInit { flow: flow.as_ref(), factor: 2.0 }
            };
            let grid = c.patch_grid(l, h, w).unwrap();
            let (t, mut patches) = time(runs, || {
                let init = PatchInit { ..init };
                cpu::dis_patch_search(i0, d0, i1, init, grid, c.iterations).unwrap()
            });
            rows.push((tag("patch search"), t));
            if c.propagates_level(l) {
                let (t, next) =
                    time(runs, || cpu::dis_propagate(i0, i1, &patches, grid, c.propagation_margin).unwrap());
                rows.push((tag("propagation"), t));
                patches = next;
            }
            let (t, mut dense) = time(runs, || cpu::dis_densify(i0, i1, &patches, grid).unwrap());
            rows.push((tag("densify"), t));
            for k in 0..c.refine_iterations_at(l) {
                let (t, next) = time(runs, || cpu::dis_refine(i0, d0, i1, d1, &dense, w8, c.refine_solver()).unwrap());
                rows.push((tag(&format!("refine {k}")), t));
                dense = next;
            }
            flow = Some(dense);
        }
        let (h, w) = (f0.levels[0].shape.h, f0.levels[0].shape.w);
        let flow = flow.unwrap();
        let mut factor = (1u32 << c.finest_level) as f32;
        let mut staged = flow.clone();
        if c.finest_level > 0 {
            let (i0, i1) = (&f0.levels[0], &f1.levels[0]);
            if c.full_refine_iterations > 0 || c.lk_steps == 0 {
                let (t, up) = time(runs, || cpu::flow_upsample(&flow, h, w, factor).unwrap());
                rows.push(("upsample to full resolution".into(), t));
                (staged, factor) = (up, 1.0);
            }
            for k in 0..c.full_refine_iterations {
                let (d0, d1) = (f0.gradients[0].as_ref().unwrap(), f1.gradients[0].as_ref().unwrap());
                let (t, next) = time(runs, || cpu::dis_refine(i0, d0, i1, d1, &staged, w8, c.refine_solver()).unwrap());
                rows.push((format!("full resolution ({w}x{h}) refine {k}"), t));
                staged = next;
            }
            for k in 0..c.lk_steps {
                let lk = c.lucas_kanade();
                let (t, next) = time(runs, || cpu::dis_lucas_kanade(i0, i1, &staged, factor, lk).unwrap());
                let upsampled = if factor != 1.0 { ", upsampling as it reads" } else { "" };
                rows.push((format!("full resolution ({w}x{h}) Lucas-Kanade step {k}{upsampled}"), t));
                (staged, factor) = (next, 1.0);
            }
        }
        // The stages timed here are the flow's own: the same result, bit for bit.
        assert!(staged.data == whole.data, "the staged schedule no longer matches dis_flow_cpu");
    });
    let sum: f64 = rows.iter().skip(1).map(|r| r.1).sum();
    println!("dis flow stages, CPU backend, {width}x{height}, median of {runs} runs (ms)");
    for (name, t) in &rows {
        println!("{name:<44} {t:8.3}  {:5.1} %", 100.0 * t / sum);
    }
    println!("{:<44} {sum:8.3}", "sum of the pair's stages");
    println!("{:<44} {total:8.3}", "flow_cpu, the pair as one call");
}

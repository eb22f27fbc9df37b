use deepavo::cpu;
use deepavo::cpu::Tensor;
use deepavo::flow::classical::*;
use deepavo::layers::Shape3;
use std::time::Instant;
fn main() {
    let (w, h) = (614usize, 186usize);
    let a: Vec<u8> = (0..w * h * 3).map(|i| ((i * 37 + (i / 1842) * 11) % 251) as u8).collect();
    let b: Vec<u8> = (0..w * h * 3).map(|i| (((i + 6) * 37 + (i / 1842) * 11) % 251) as u8).collect();
    let config = ClassicalConfig::odometry();
    let mut t = std::collections::BTreeMap::<&str, f64>::new();
    for _ in 0..20 {
        let s = Instant::now();
        let f0 = frame_pyramid_cpu(&config, &grey_from_pixels(&a, w, h, 3).unwrap()).unwrap();
        let f1 = frame_pyramid_cpu(&config, &grey_from_pixels(&b, w, h, 3).unwrap()).unwrap();
        *t.entry("pyramid x2").or_default() += s.elapsed().as_secs_f64();
        let n = f0.levels.len();
        let mut flow: Option<Tensor> = None;
        for l in (config.finest_level..n).rev() {
            let (hh, ww) = (f0.levels[l].shape.h, f0.levels[l].shape.w);
            let s = Instant::now();
            let mut u = match flow.take() {
                None => Tensor::zeros(Shape3::new(2, hh, ww)),
                Some(c) => {
                    let sc = [ww as f32 / c.shape.w as f32, hh as f32 / c.shape.h as f32];
                    cpu::resize_bilinear(&c, hh, ww, sc).unwrap()
                }
            };
            *t.entry("resize").or_default() += s.elapsed().as_secs_f64();
            if config.searches_level(l) {
                let s = Instant::now();
                u = cpu::flow_search(&f0.levels[l], &f1.levels[l], &u, config.search_radius, config.search_patch)
                    .unwrap();
                *t.entry("search").or_default() += s.elapsed().as_secs_f64();
                let s = Instant::now();
                u = cpu::median_filter(&u, config.median_radius).unwrap();
                *t.entry("median").or_default() += s.elapsed().as_secs_f64();
            }
            let mut dual = Tensor::zeros(Shape3::new(4, hh, ww));
            for _ in 0..config.warps {
                let s = Instant::now();
                let state =
                    cpu::tvl1_warp(&f0.levels[l], &f1.levels[l], f1.gradients[l].as_ref().unwrap(), &u).unwrap();
                *t.entry("warp").or_default() += s.elapsed().as_secs_f64();
                let s = Instant::now();
                for _ in 0..config.iterations {
                    cpu::tvl1_update_u(&state, &dual, &mut u, config.lambda, config.theta);
                    cpu::tvl1_update_p(&u, &mut dual, config.tau, config.theta);
                }
                *t.entry("tvl1 iters").or_default() += s.elapsed().as_secs_f64();
                let s = Instant::now();
                u = cpu::median_filter(&u, config.median_radius).unwrap();
                *t.entry("median").or_default() += s.elapsed().as_secs_f64();
            }
            flow = Some(u);
        }
        let s = Instant::now();
        let f = flow.unwrap();
        let sc = [w as f32 / f.shape.w as f32, h as f32 / f.shape.h as f32];
        let _ = cpu::resize_bilinear(&f, h, w, sc).unwrap();
        *t.entry("resize").or_default() += s.elapsed().as_secs_f64();
    }
    let total: f64 = t.values().sum();
    for (k, v) in &t {
        println!("{k:12} {:7.2} ms", v / 20.0 * 1e3);
    }
    println!("total {:.2} ms; levels {:?}", total / 20.0 * 1e3, config.level_sizes(h, w).unwrap());
}

//! Time one decoder checkpoint on every available kernel path, interleaved.
//! `cargo run --release --example decoder_paths CHECKPOINT [threads] [batch] [reps] [path]`
use std::time::Instant;

use ndarray::{Array2, Array3};
use zerotouch::kernels::KernelPath;
use zerotouch::model::ContactDecoder;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let path = args
        .get(1)
        .expect("usage: decoder_paths CHECKPOINT [threads] [batch] [reps] [path]");
    let arg = |i: usize, d: usize| args.get(i).and_then(|s| s.parse().ok()).unwrap_or(d);
    let (threads, batch, reps) = (arg(2, 2), arg(3, 1), arg(4, 15));
    let paths: Vec<KernelPath> = KernelPath::ALL
        .into_iter()
        .filter(|p| p.available() && args.get(5).is_none_or(|only| only == p.as_str()))
        .collect();
    let mut decoders: Vec<ContactDecoder> = paths
        .iter()
        .map(|&p| {
            let mut d = ContactDecoder::load(path.as_ref(), Some(threads)).unwrap();
            d.set_kernel(p);
            d
        })
        .collect();
    let c = decoders[0].config().clone();
    let visual = Array3::from_shape_fn((batch, 256, c.visual_dim), |(b, n, k)| {
        (((b * 7 + n * 13 + k * 5) % 17) as f32 - 8.0) / 8.0
    });
    let gripper = Array2::from_elem((batch, c.state_dim), 0.3f32);
    let gravity = Array2::from_shape_vec((batch, 3), [0.0f32, 0.0, -1.0].repeat(batch)).unwrap();
    let mut times = vec![Vec::new(); paths.len()];
    for rep in 0..reps + 2 {
        for (i, d) in decoders.iter_mut().enumerate() {
            let t = Instant::now();
            d.predict(visual.view(), gripper.view(), gravity.view(), false)
                .unwrap();
            if rep >= 2 {
                times[i].push(t.elapsed().as_secs_f64() * 1e3 / batch as f64);
            }
        }
    }
    for (p, mut t) in paths.iter().zip(times) {
        t.sort_by(|a, b| a.partial_cmp(b).unwrap());
        println!(
            "{:12} batch {batch}: {:8.2} ms per sample (median of {reps})",
            p.as_str(),
            t[t.len() / 2]
        );
    }
}

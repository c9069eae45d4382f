//! Time one ViT (a transformers `Dinov2Model` folder) on every available
//! kernel path, interleaved, at 224 x 224.
//! `cargo run --release --example encoder_paths FOLDER [threads] [batch] [reps] [path]`
//! (`path`: time only that kernel path, e.g. under a profiler).
use std::time::Instant;

use ndarray::Array4;
use zerotouch::kernels::KernelPath;
use zerotouch::vision::VisualEncoder;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let folder = args
        .get(1)
        .expect("usage: encoder_paths FOLDER [threads] [batch] [reps] [path]");
    let arg = |i: usize, d: usize| args.get(i).and_then(|s| s.parse().ok()).unwrap_or(d);
    let (threads, batch, reps) = (arg(2, 2), arg(3, 1), arg(4, 9));
    let bytes = std::fs::read(format!("{folder}/model.safetensors")).unwrap();
    let config = std::fs::read_to_string(format!("{folder}/config.json")).unwrap();
    let paths: Vec<KernelPath> = KernelPath::ALL
        .into_iter()
        .filter(|p| p.available() && args.get(5).is_none_or(|name| name == p.as_str()))
        .collect();
    let encoders: Vec<VisualEncoder> = paths
        .iter()
        .map(|&p| VisualEncoder::from_bytes_on(&bytes, Some(&config), Some(threads), p).unwrap())
        .collect();
    let pixels = Array4::from_shape_fn((batch, 3, 224, 224), |(b, c, y, x)| {
        (((b * 7 + c * 3 + y * 13 + x * 5) % 17) as f32 - 8.0) / 4.0
    });
    let mut times = vec![Vec::new(); paths.len()];
    for rep in 0..reps + 1 {
        for (i, e) in encoders.iter().enumerate() {
            let t = Instant::now();
            e.encode_pixels(pixels.view(), false).unwrap();
            if rep >= 1 {
                times[i].push(t.elapsed().as_secs_f64() * 1e3 / batch as f64);
            }
        }
    }
    for (p, mut t) in paths.iter().zip(times) {
        t.sort_by(|a, b| a.partial_cmp(b).unwrap());
        println!(
            "{:12} batch {batch}: {:8.2} ms per image (median of {reps})",
            p.as_str(),
            t[t.len() / 2]
        );
    }
}

use super::*;
use ndarray::{Array2, Array4, ShapeBuilder};
use proptest::prelude::*;

fn wrench_rows(rows: &[[f32; 6]]) -> Array2<f32> {
    Array2::from_shape_vec((rows.len(), 6), rows.iter().flatten().copied().collect()).unwrap()
}

#[test]
fn wrench_hand_computed() {
    // Episode 7: frames |err| Fx = 1, 3 -> 2; episode 2: one frame, |err| Fx = 4.
    let pred = wrench_rows(&[[1.0; 6], [3.0; 6], [-4.0; 6]]);
    let target = Array2::<f32>::zeros((3, 6));
    let t = wrench_mae(pred.view(), target.view(), &[7, 7, 2], None).unwrap();
    assert_eq!(t.episodes, vec![2, 7]);
    assert_eq!(t.mae[0][0], 4.0);
    assert_eq!(t.mae[1][5], 2.0);
    assert_eq!(t.mean()[2], 3.0);
    // Masking out episode 2 drops it.
    let t = wrench_mae(
        pred.view(),
        target.view(),
        &[7, 7, 2],
        Some(&[true, false, false]),
    )
    .unwrap();
    assert_eq!(t.episodes, vec![7]);
    assert_eq!(t.dropped, vec![2]);
    assert_eq!(t.mean()[0], 1.0);
}

#[test]
fn deformation_scaled_and_fortran() {
    let n = 5;
    let mut pred = Array4::<f32>::zeros((n, 2, 3, 3));
    for (i, v) in pred.iter_mut().enumerate() {
        *v = (i % 7) as f32 * 0.25;
    }
    let target = Array4::<f32>::zeros((n, 2, 3, 3));
    let ids = [0, 0, 1, 1, 1];
    let sc = [0.5, 2.0, 4.0];
    let scale = Some(sc);
    let c = deformation_mae(
        pred.view().into_dyn(),
        target.view().into_dyn(),
        &ids,
        scale,
        None,
    )
    .unwrap();
    // Independent reference: loop over frames and channels.
    let frame = |i: usize| {
        let s: f64 = pred
            .index_axis(Axis(0), i)
            .indexed_iter()
            .map(|((_, _, ch), v)| f64::from(*v) / f64::from(sc[ch]))
            .sum();
        s / 18.0
    };
    let e0 = (frame(0) + frame(1)) / 2.0;
    let e1 = (frame(2) + frame(3) + frame(4)) / 3.0;
    assert!((c.mae[0] - e0).abs() < 1e-12 && (c.mae[1] - e1).abs() < 1e-12);
    // A Fortran-ordered copy gives bit-identical numbers.
    let mut fpred = Array4::<f32>::zeros((n, 2, 3, 3).f());
    fpred.assign(&pred);
    let f = deformation_mae(
        fpred.view().into_dyn(),
        target.view().into_dyn(),
        &ids,
        scale,
        None,
    )
    .unwrap();
    assert_eq!(c, f);
}

#[test]
fn deformation_non_finite_names_argument() {
    let pred = Array4::<f32>::zeros((2, 1, 1, 3));
    let mut target = Array4::<f32>::zeros((2, 1, 1, 3));
    target[[1, 0, 0, 2]] = f32::NAN;
    let err = deformation_mae(
        pred.view().into_dyn(),
        target.view().into_dyn(),
        &[0, 1],
        None,
        None,
    )
    .unwrap_err();
    assert!(err.to_string().starts_with("target:"), "{err}");
}

#[test]
fn fstar_median_and_precontact() {
    // Episode 0: pre-contact preds -2, -4 (median -3), reference -2.5.
    // Episode 1: no reference. Episode 2: contact from the first frame (no eligible frame).
    let pred = [-2.0, -4.0, -9.0, -1.0, -7.0, -7.0];
    let nan = f32::NAN;
    let reference = [-2.5, -2.5, -2.5, nan, -1.0, -1.0];
    let fz = [0.0, -0.1, -3.0, 0.0, -1.0, 0.0];
    let ids = [0, 0, 0, 1, 2, 2];
    let t = fstar_errors(&pred, &reference, &ids, None, Some(&fz), 0.2).unwrap();
    assert_eq!(t.prediction[0], -3.0);
    assert_eq!(t.eligible_frames, vec![2, 1, 0]);
    let e = t.errors();
    assert_eq!(e.episodes, 1);
    assert_eq!(e.mae, 0.5);
    assert_eq!(e.signed, -0.5);
    // Inconsistent references within an episode are an error.
    let bad = [-2.5, -2.0, -2.5, nan, -1.0, -1.0];
    assert!(fstar_errors(&pred, &bad, &ids, None, None, 0.2).is_err());
}

#[test]
fn reduction_percent_matches_paper() {
    let d = reduction_percent(2.017, 0.531).unwrap();
    assert!((d - 73.67).abs() < 0.01);
    assert!(reduction_percent(0.0, 1.0).is_err());
}

#[test]
fn errors_are_reported_not_panics() {
    let p = Array2::<f32>::zeros((3, 6));
    assert!(wrench_mae(p.view(), p.view(), &[0, 0], None).is_err());
    assert!(wrench_mae(p.view(), p.view(), &[0, 0, 0], Some(&[true])).is_err());
    let q = Array2::<f32>::zeros((3, 5));
    assert!(wrench_mae(p.view(), q.view(), &[0, 0, 0], None).is_err());
    let e = Array2::<f32>::zeros((0, 6));
    assert!(wrench_mae(e.view(), e.view(), &[], None).is_err());
    assert!(Accumulator::from_bytes(b"ZTMA\x01").is_err());
    assert!(Accumulator::from_bytes(&[]).is_err());
}

type Data = (Vec<i64>, Array2<f32>, Array2<f32>, Vec<f32>, Vec<f32>);

fn random_chunk_data(n: usize, seed: u64) -> Data {
    let mut x = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut ids: Vec<i64> = (0..n).map(|_| (next() * 5.0) as i64).collect();
    ids.sort();
    let p = Array2::from_shape_fn((n, 6), |_| (next() * 10.0 - 5.0) as f32);
    let t = Array2::from_shape_fn((n, 6), |_| (next() * 10.0 - 5.0) as f32);
    let fp: Vec<f32> = (0..n).map(|_| (next() * -5.0) as f32).collect();
    let fz: Vec<f32> = (0..n).map(|_| (next() * -0.4) as f32).collect();
    (ids, p, t, fp, fz)
}

proptest! {
    #[test]
    fn chunks_and_shards_equal_one_pass(n in 1usize..80, seed in 0u64..1000, cut in 0usize..80) {
        let (ids, p, t, fp, fz) = random_chunk_data(n, seed);
        let reference: Vec<f32> = ids.iter().map(|&i| if i % 2 == 0 { -(i as f32) } else { f32::NAN }).collect();
        let config = Config { deformation_scale: None, contact_threshold: 0.2 };
        let chunk = |a: usize, b: usize| {
            let mut c = Chunk::new(&ids[a..b], Names::ACCUMULATOR);
            c.wrench = Some((p.slice(ndarray::s![a..b, ..]), t.slice(ndarray::s![a..b, ..])));
            c.fstar = Some((&fp[a..b], &reference[a..b]));
            c.fz = Some(&fz[a..b]);
            c
        };
        let mut one = Accumulator::new(config).unwrap();
        one.update(&chunk(0, n)).unwrap();
        let cut = cut.min(n);
        let mut first = Accumulator::new(config).unwrap();
        let mut second = Accumulator::new(config).unwrap();
        if cut > 0 { first.update(&chunk(0, cut)).unwrap(); }
        if cut < n { second.update(&chunk(cut, n)).unwrap(); }
        let mut merged = first.clone();
        merged.merge(&second).unwrap();
        // Debug text is exact (shortest round-trip floats) and treats NaN as equal.
        prop_assert_eq!(format!("{:?}", one.compute()), format!("{:?}", merged.compute()));
        let round = Accumulator::from_bytes(&merged.to_bytes()).unwrap();
        prop_assert_eq!(format!("{:?}", round.compute()), format!("{:?}", one.compute()));
    }
}

#[test]
fn frame_kernels_agree_bit_for_bit() {
    let p: Vec<f32> = (0..1299)
        .map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.013)
        .collect();
    let t: Vec<f32> = (0..1299)
        .map(|i| ((i * 11 % 89) as f32 - 40.0) * 0.021)
        .collect();
    for scale in [None, Some([0.5, 2.0, 3.0])] {
        let fast = frame_kernel()(&p, &t, scale);
        assert_eq!(fast.to_bits(), frame_error_generic(&p, &t, scale).to_bits());
        // Against a plain sequential sum (a different order: equal to rounding).
        let s = scale.unwrap_or([1.0; 3]);
        let plain: f64 = p
            .iter()
            .zip(&t)
            .enumerate()
            .map(|(i, (a, b))| (f64::from(*a) - f64::from(*b)).abs() / f64::from(s[i % 3]))
            .sum::<f64>()
            / p.len() as f64;
        assert!((fast - plain).abs() < 1e-12 * plain.abs());
    }
}

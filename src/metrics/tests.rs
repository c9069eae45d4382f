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
    // Subnormal baselines and results beyond f64 are errors, never infinities.
    assert!(reduction_percent(1e-320, 1.0).is_err());
    assert!(reduction_percent(1e-300, 1e300).is_err());
    // A difference that overflows f64 still gives its finite result.
    assert_eq!(reduction_percent(f64::MAX, -f64::MAX).unwrap(), 200.0);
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
    fn chunks_and_shards_equal_one_pass(
        n in 1usize..80,
        seed in 0u64..1000,
        shard_of in proptest::collection::vec(0usize..4, 80),
        order in Just([0usize, 1, 2, 3]).prop_shuffle(),
        positioned in any::<bool>(),
    ) {
        let (ids, p, t, fp, fz) = random_chunk_data(n, seed);
        let reference: Vec<f32> = ids.iter().map(|&i| if i % 2 == 0 { -(i as f32) } else { f32::NAN }).collect();
        let pos: Vec<i64> = (0..n as i64).collect();
        let config = Config { deformation_scale: None, contact_threshold: 0.2 };
        let mut one = Accumulator::new(config).unwrap();
        let mut all = Chunk::new(&ids, Names::ONE_SHOT);
        all.wrench = Some((p.view(), t.view()));
        all.fstar = Some((&fp, &reference));
        all.fz = Some(&fz);
        one.update(&all).unwrap();
        // Any partition of the frames into 4 shards, merged in any order (with
        // positions), or contiguous shards in time order (without).
        let shard_of: Vec<usize> = if positioned {
            shard_of[..n].to_vec()
        } else {
            let mut s = shard_of[..n].to_vec();
            s.sort();
            s
        };
        let order = if positioned { order } else { [0, 1, 2, 3] };
        let mut shards = Vec::new();
        for k in 0..4 {
            let rows: Vec<usize> = (0..n).filter(|&i| shard_of[i] == k).collect();
            let mut acc = Accumulator::new(config).unwrap();
            if !rows.is_empty() {
                let sid: Vec<i64> = rows.iter().map(|&i| ids[i]).collect();
                let sp = p.select(Axis(0), &rows);
                let st = t.select(Axis(0), &rows);
                let sfp: Vec<f32> = rows.iter().map(|&i| fp[i]).collect();
                let sref: Vec<f32> = rows.iter().map(|&i| reference[i]).collect();
                let sfz: Vec<f32> = rows.iter().map(|&i| fz[i]).collect();
                let spos: Vec<i64> = rows.iter().map(|&i| pos[i]).collect();
                let mut c = Chunk::new(&sid, Names::ONE_SHOT);
                c.wrench = Some((sp.view(), st.view()));
                c.fstar = Some((&sfp, &sref));
                c.fz = Some(&sfz);
                c.frame_index = positioned.then_some(&spos[..]);
                acc.update(&c).unwrap();
            }
            shards.push(acc);
        }
        let mut merged = Accumulator::new(config).unwrap();
        for k in order {
            let back = Accumulator::from_bytes(&shards[k].to_bytes()).unwrap();
            let r = merged.merge(&back);
            if positioned {
                r.unwrap();
            } else if r.is_err() {
                // Undecidable without positions: refused, never silently wrong.
                return Ok(());
            }
        }
        // Debug text is exact (shortest round-trip floats) and treats NaN as equal.
        prop_assert_eq!(format!("{:?}", one.compute()), format!("{:?}", merged.compute()));
    }
}

const NO_REFERENCE: [f32; 8] = [f32::NAN; 8];

fn fstar_chunk<'a>(
    ids: &'a [i64],
    fp: &'a [f32],
    fz: &'a [f32],
    pos: Option<&'a [i64]>,
) -> Chunk<'a> {
    let mut c = Chunk::new(ids, Names::ONE_SHOT);
    c.fstar = Some((fp, &NO_REFERENCE[..fp.len()]));
    c.fz = Some(fz);
    c.frame_index = pos;
    c
}

#[test]
fn reverse_merge_without_positions_is_refused_and_with_positions_exact() {
    // Episode 0: frames 0, 1 before contact, contact at 2, frame 3 after.
    let fp = [-1.0, -2.0, -3.0, -4.0];
    let fz = [0.0, 0.0, -1.0, 0.0];
    let ids = [0i64; 4];
    let config = Config::default();
    let shard = |a: usize, b: usize, pos: Option<&[i64]>| {
        let mut acc = Accumulator::new(config).unwrap();
        let pos = pos.map(|p| &p[a..b]);
        acc.update(&fstar_chunk(&ids[a..b], &fp[a..b], &fz[a..b], pos))
            .unwrap();
        acc
    };
    let (first, second) = (shard(0, 3, None), shard(3, 4, None));
    let mut rev = second.clone();
    let err = rev.merge(&first).unwrap_err();
    assert!(err.to_string().contains("frame_index"), "{err}");
    assert_eq!(rev, second, "a refused merge leaves the state unchanged");
    let pos = [0i64, 1, 2, 3];
    let (first, second) = (shard(0, 3, Some(&pos)), shard(3, 4, Some(&pos)));
    let mut rev = second.clone();
    rev.merge(&first).unwrap();
    let t = rev.compute().fstar.unwrap();
    assert_eq!(t.prediction, vec![-1.5]);
    assert_eq!(t.eligible_frames, vec![2]);
    // Merging a state into itself repeats its positions: an error, not a wrong median.
    let mut twice = first.clone();
    assert!(twice.merge(&first).is_err());
    // Mixing frames with and without positions in one episode is an error.
    let mut mixed = shard(0, 3, None);
    assert!(mixed.merge(&shard(3, 4, Some(&pos))).is_err());
}

#[test]
fn merged_frame_counts_are_checked_not_wrapped() {
    let p = Array2::<f32>::zeros((1, 6));
    let mut c = Chunk::new(&[0], Names::ONE_SHOT);
    c.wrench = Some((p.view(), p.view()));
    let mut acc = Accumulator::new(Config::default()).unwrap();
    acc.update(&c).unwrap();
    acc.episodes.get_mut(&0).unwrap().wrench_frames = MAX_FRAMES;
    let before = acc.clone();
    let one = {
        let mut a = Accumulator::new(Config::default()).unwrap();
        a.update(&c).unwrap();
        a
    };
    assert!(acc.merge(&one).is_err());
    assert_eq!(acc, before);
}

#[test]
fn invalid_state_bytes_are_rejected() {
    let p = Array2::<f32>::ones((2, 6));
    let z = Array2::<f32>::zeros((2, 6));
    let mut c = Chunk::new(&[4, 4], Names::ONE_SHOT);
    c.wrench = Some((p.view(), z.view()));
    let mut acc = Accumulator::new(Config::default()).unwrap();
    acc.update(&c).unwrap();
    let good = acc.to_bytes();
    assert_eq!(Accumulator::from_bytes(&good).unwrap(), acc);
    // Layout: magic 4, version 4, scale flag 1, threshold 4, count 8, id 8, flags 1,
    // reference 4, wrench frames 8, then 6 sums (u32 count + f64 partials).
    let flags_at = 4 + 4 + 1 + 4 + 8 + 8;
    let frames_at = flags_at + 1 + 4;
    let first_partial = frames_at + 8 + 4;
    let mut bad = good.clone();
    bad[flags_at] |= 0x80;
    assert!(Accumulator::from_bytes(&bad).is_err(), "undefined flag bit");
    let mut bad = good.clone();
    bad[frames_at..frames_at + 8].copy_from_slice(&(1u64 << 63).to_le_bytes());
    assert!(
        Accumulator::from_bytes(&bad).is_err(),
        "frame count beyond int64"
    );
    let mut bad = good.clone();
    bad[first_partial..first_partial + 8].copy_from_slice(&(-2.0f64).to_le_bytes());
    assert!(Accumulator::from_bytes(&bad).is_err(), "negative error sum");
    let mut bad = good.clone();
    bad[frames_at..frames_at + 8].copy_from_slice(&0u64.to_le_bytes());
    assert!(
        Accumulator::from_bytes(&bad).is_err(),
        "a sum without frames"
    );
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

/// The exact per-episode wrench MAE by definition: ExactSum of every term.
fn wrench_reference(p: &[f32], t: &[f32], ep: &[i64]) -> Vec<(i64, [f64; 6])> {
    let mut ids: Vec<i64> = ep.to_vec();
    ids.sort_unstable();
    ids.dedup();
    ids.iter()
        .map(|&id| {
            let frames: Vec<usize> = (0..ep.len()).filter(|&i| ep[i] == id).collect();
            let mae = std::array::from_fn(|c| {
                let mut s = exact::ExactSum::new();
                for &i in &frames {
                    s.add((f64::from(p[i * 6 + c]) - f64::from(t[i * 6 + c])).abs());
                }
                s.value() / frames.len() as f64
            });
            (id, mae)
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// Sorted ids take the lane-summed block path (or, when its exactness bound
    /// fails, the term-by-term one): both give the exact sums bit for bit, the
    /// same as interleaved ids (always term by term).
    #[test]
    fn wrench_block_path_is_exact(
        lens in proptest::collection::vec(1usize..40, 1..5),
        values in proptest::collection::vec(
            prop_oneof![
                -4.0f32..4.0,
                Just(0.0f32),
                (-1.0f32..1.0).prop_map(|v| v * 1e-30),
                (-1.0f32..1.0).prop_map(|v| v * 1e30),
                (-1.0f32..1.0).prop_map(|v| v * 1e-7),
            ],
            960,
        ),
    ) {
        let ep: Vec<i64> = lens.iter().enumerate().flat_map(|(e, &l)| vec![e as i64 * 3; l]).collect();
        let n = ep.len();
        let p = &values[..n * 6];
        let t: Vec<f32> = values[values.len() - n * 6..].iter().rev().copied().collect();
        let pa = Array2::from_shape_vec((n, 6), p.to_vec()).unwrap();
        let ta = Array2::from_shape_vec((n, 6), t.clone()).unwrap();
        let got = wrench_mae(pa.view(), ta.view(), &ep, None).unwrap();
        let want = wrench_reference(p, &t, &ep);
        prop_assert_eq!(got.episodes.len(), want.len());
        for (e, (id, mae)) in want.iter().enumerate() {
            prop_assert_eq!(got.episodes[e], *id);
            prop_assert_eq!(got.mae[e].map(f64::to_bits), mae.map(f64::to_bits));
        }
        // Interleaved (reversed) order of the same frames: the same numbers.
        let order: Vec<usize> = (0..n).rev().collect();
        let rp: Vec<f32> = order.iter().flat_map(|&i| p[i * 6..i * 6 + 6].to_vec()).collect();
        let rt: Vec<f32> = order.iter().flat_map(|&i| t[i * 6..i * 6 + 6].to_vec()).collect();
        let rep: Vec<i64> = order.iter().map(|&i| ep[i]).collect();
        let rpa = Array2::from_shape_vec((n, 6), rp).unwrap();
        let rta = Array2::from_shape_vec((n, 6), rt).unwrap();
        let again = wrench_mae(rpa.view(), rta.view(), &rep, None).unwrap();
        prop_assert_eq!(&again.mae, &got.mae);
    }
}

#[test]
fn wrench_lane_kernels_agree_bit_for_bit() {
    let p: Vec<f32> = (0..6 * 97)
        .map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.013)
        .collect();
    let t: Vec<f32> = (0..6 * 97)
        .map(|i| ((i * 11 % 89) as f32 - 40.0) * 0.021)
        .collect();
    let (a, la) = wrench_kernel()(&p, &t);
    let (b, lb) = wrench_lanes_generic(&p, &t);
    assert_eq!(la, lb);
    assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits));
}

#[test]
fn wrench_non_finite_errors_same_with_and_without_the_fused_check() {
    // Sorted ids and no mask read finiteness off the block sums; an all-true
    // mask takes the separate checks. Both must word the same error.
    let n = 300;
    let ep: Vec<i64> = (0..n).map(|i| (i / 37) as i64).collect();
    let base: Vec<f32> = (0..n * 6).map(|i| (i % 13) as f32 * 0.5 - 3.0).collect();
    let keep = vec![true; n];
    let cases = [
        (false, 5, f32::NAN),
        (true, 5, f32::NAN),
        (false, 6 * 200 + 2, f32::INFINITY),
        (true, n * 6 - 1, f32::NEG_INFINITY),
    ];
    for (in_target, at, bad) in cases {
        let mut p = base.clone();
        let mut t: Vec<f32> = base.iter().map(|v| v * 0.5).collect();
        // A later bad value in the other array: the first argument's error wins.
        if in_target {
            t[at] = bad;
        } else {
            p[at] = bad;
            t[n * 6 - 2] = f32::NAN;
        }
        let pa = Array2::from_shape_vec((n, 6), p).unwrap();
        let ta = Array2::from_shape_vec((n, 6), t).unwrap();
        let fused = wrench_mae(pa.view(), ta.view(), &ep, None).unwrap_err();
        let checked = wrench_mae(pa.view(), ta.view(), &ep, Some(&keep)).unwrap_err();
        assert_eq!(fused.to_string(), checked.to_string());
        let name = if in_target { "target" } else { "pred" };
        assert!(fused.to_string().contains(name), "{fused}");
    }
}

#[test]
fn wrench_sorted_and_masked_paths_agree_bit_for_bit() {
    // Large and tiny magnitudes in one episode make the lane bound fail, so
    // that block is summed term by term; the others take the lane sums.
    let n = 120;
    let ep: Vec<i64> = (0..n).map(|i| (i / 40) as i64).collect();
    let mut p: Vec<f32> = (0..n * 6)
        .map(|i| ((i * 7 % 23) as f32 - 11.0) * 0.1)
        .collect();
    p[3] = 3e30;
    p[9] = 1e-30;
    let t: Vec<f32> = (0..n * 6)
        .map(|i| ((i * 5 % 19) as f32 - 9.0) * 0.2)
        .collect();
    let pa = Array2::from_shape_vec((n, 6), p).unwrap();
    let ta = Array2::from_shape_vec((n, 6), t).unwrap();
    let a = wrench_mae(pa.view(), ta.view(), &ep, None).unwrap();
    let b = wrench_mae(pa.view(), ta.view(), &ep, Some(&vec![true; n])).unwrap();
    assert_eq!(a, b);
    assert_eq!(a.episodes, vec![0, 1, 2]);
}

#[test]
fn fstar_runs_and_interleaved_frames_agree() {
    // Two episodes of 150 frames (more than one 64-frame block), NaN references
    // at the start of one, contact from frame 30 (episode 0) and none (episode 1).
    let n = 150;
    let mut ep = Vec::new();
    let (mut pred, mut reference, mut fz) = (Vec::new(), Vec::new(), Vec::new());
    for e in 0..2i64 {
        for i in 0..n {
            ep.push(e * 5);
            pred.push(-((i * 7 % 31) as f32) * 0.1 - e as f32);
            reference.push(if e == 1 && i < 70 {
                f32::NAN
            } else {
                -1.5 - e as f32
            });
            fz.push(if e == 0 && i >= 30 { -1.0 } else { 0.0 });
        }
    }
    // Interleaved: frames of the two episodes alternate (time order kept).
    let order: Vec<usize> = (0..n).flat_map(|i| [i, n + i]).collect();
    let pick = |v: &[f32]| order.iter().map(|&i| v[i]).collect::<Vec<f32>>();
    let ep_i: Vec<i64> = order.iter().map(|&i| ep[i]).collect();
    let run = |ep: &[i64], pred: &[f32], reference: &[f32], fz: &[f32]| {
        fstar_errors(pred, reference, ep, None, Some(fz), 0.2)
    };
    let a = run(&ep, &pred, &reference, &fz).unwrap();
    let b = run(&ep_i, &pick(&pred), &pick(&reference), &pick(&fz)).unwrap();
    assert_eq!(a, b);
    assert_eq!(a.eligible_frames, vec![30, 150]);
    assert_eq!(a.reference, vec![-1.5, -2.5]);
    // A second reference value late in an episode: the same error either way.
    let mut bad = reference.clone();
    bad[n + 140] = -9.0;
    let ea = run(&ep, &pred, &bad, &fz).unwrap_err();
    let eb = run(&ep_i, &pick(&pred), &pick(&bad), &pick(&fz)).unwrap_err();
    assert_eq!(ea.to_string(), eb.to_string());
    assert!(ea.to_string().contains("episode 5"), "{ea}");
}

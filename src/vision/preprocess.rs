//! Image preprocessing as transformers' `BitImageProcessor` does it for DINOv2
//! (`preprocessor_config.json`): resize the shortest edge to 256 with Pillow's
//! bicubic filter, centre-crop 224, rescale by 1/255, ImageNet mean and std.
//!
//! The resize reproduces Pillow's `ImagingResample` on 8-bit images exactly:
//! a separable convolution (horizontal pass first) whose support grows with the
//! downscale factor, cubic kernel a = -0.5, weights normalised per output pixel
//! and rounded to 22-bit fixed point, and each pass rounded and clipped to uint8.

use crate::error::{Error, Result};

/// ImageNet mean and std (DINOv2's `image_mean` / `image_std`).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Largest accepted image side and resize / crop size, in pixels.
pub const MAX_SIDE: usize = 16384;

/// What `encode` does to a uint8 HWC RGB image before the ViT.
#[derive(Debug, Clone, PartialEq)]
pub struct Preprocess {
    /// Resize so the shortest edge has this length (aspect kept, long edge
    /// `int(size * long / short)` as transformers computes it). None: no resize.
    pub shortest_edge: Option<usize>,
    /// Centre-crop to (height, width) (zero padding where the image is smaller,
    /// as transformers does). None: no crop; the resized image is instead
    /// resized to the nearest multiple of the patch size on each side.
    pub crop: Option<[usize; 2]>,
    pub mean: [f32; 3],
    pub std: [f32; 3],
}

impl Default for Preprocess {
    fn default() -> Self {
        Preprocess {
            shortest_edge: Some(256),
            crop: Some([224, 224]),
            mean: IMAGENET_MEAN,
            std: IMAGENET_STD,
        }
    }
}

const PRECISION_BITS: u32 = 32 - 8 - 2;

fn bicubic_filter(x: f64) -> f64 {
    const A: f64 = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * A
    } else {
        0.0
    }
}

/// Pillow's `precompute_coeffs` + `normalize_coeffs_8bpc` for one axis:
/// per output index the first input index, the tap count and fixed-point weights.
struct Coeffs {
    ksize: usize,
    bounds: Vec<(usize, usize)>,
    weights: Vec<i32>,
}

fn coeffs(input: usize, output: usize) -> Coeffs {
    let scale = input as f64 / output as f64;
    let filterscale = scale.max(1.0);
    let support = 2.0 * filterscale;
    let ksize = support.ceil() as usize * 2 + 1;
    let mut bounds = Vec::with_capacity(output);
    let mut weights = vec![0i32; output * ksize];
    let mut k = vec![0.0f64; ksize];
    for xx in 0..output {
        let center = (xx as f64 + 0.5) * scale;
        let ss = 1.0 / filterscale;
        // (int) truncation towards zero of a value that may be negative.
        let xmin = ((center - support + 0.5) as i64).max(0) as usize;
        let xmax = ((center + support + 0.5) as i64).min(input as i64) as usize;
        let count = xmax.saturating_sub(xmin).min(ksize);
        let mut ww = 0.0;
        for (x, kv) in k.iter_mut().enumerate().take(count) {
            let w = bicubic_filter((x as f64 + xmin as f64 - center + 0.5) * ss);
            *kv = w;
            ww += w;
        }
        let row = &mut weights[xx * ksize..(xx + 1) * ksize];
        for (x, dst) in row.iter_mut().enumerate().take(count) {
            let w = if ww != 0.0 { k[x] / ww } else { k[x] };
            let f = w * (1u32 << PRECISION_BITS) as f64;
            *dst = if w < 0.0 {
                (-0.5 + f) as i32
            } else {
                (0.5 + f) as i32
            };
        }
        bounds.push((xmin, count));
    }
    Coeffs {
        ksize,
        bounds,
        weights,
    }
}

#[inline(always)]
fn clip8(ss: i32) -> u8 {
    (ss >> PRECISION_BITS).clamp(0, 255) as u8
}

/// Resize a (h, w, 3) uint8 image to (oh, ow) and return only the output rows
/// `rows` and columns `cols` (Pillow's result, cropped).
#[allow(clippy::too_many_arguments)]
fn resize_window(
    img: &[u8],
    h: usize,
    w: usize,
    oh: usize,
    ow: usize,
    rows: std::ops::Range<usize>,
    cols: std::ops::Range<usize>,
) -> Vec<u8> {
    let need_h = ow != w;
    let need_v = oh != h;
    let cw = cols.len();
    let half = 1i32 << (PRECISION_BITS - 1);
    // Input rows the vertical pass needs.
    let cv = need_v.then(|| coeffs(h, oh));
    let (r0, r1) = match &cv {
        Some(cv) => {
            let first = rows.clone().map(|r| cv.bounds[r].0).min().unwrap_or(0);
            let last = rows
                .clone()
                .map(|r| cv.bounds[r].0 + cv.bounds[r].1)
                .max()
                .unwrap_or(0);
            (first, last.max(first))
        }
        None => (rows.start, rows.end),
    };
    // Horizontal pass over input rows r0..r1, output columns `cols`.
    let mut tmp = vec![0u8; (r1 - r0) * cw * 3];
    if need_h {
        let ch = coeffs(w, ow);
        for y in r0..r1 {
            let src = &img[y * w * 3..(y + 1) * w * 3];
            let dst = &mut tmp[(y - r0) * cw * 3..(y - r0 + 1) * cw * 3];
            for (j, x) in cols.clone().enumerate() {
                let (xmin, count) = ch.bounds[x];
                let k = &ch.weights[x * ch.ksize..x * ch.ksize + count];
                let mut ss = [half; 3];
                for (i, &kv) in k.iter().enumerate() {
                    let p = &src[(xmin + i) * 3..(xmin + i) * 3 + 3];
                    for c in 0..3 {
                        ss[c] += p[c] as i32 * kv;
                    }
                }
                for c in 0..3 {
                    dst[j * 3 + c] = clip8(ss[c]);
                }
            }
        }
    } else {
        for y in r0..r1 {
            let src = &img[(y * w + cols.start) * 3..(y * w + cols.end) * 3];
            tmp[(y - r0) * cw * 3..(y - r0 + 1) * cw * 3].copy_from_slice(src);
        }
    }
    let Some(cv) = cv else {
        return tmp;
    };
    let mut out = vec![0u8; rows.len() * cw * 3];
    for (i, y) in rows.enumerate() {
        let (ymin, count) = cv.bounds[y];
        let k = &cv.weights[y * cv.ksize..y * cv.ksize + count];
        let dst = &mut out[i * cw * 3..(i + 1) * cw * 3];
        for (x, d) in dst.iter_mut().enumerate() {
            let mut ss = half;
            for (j, &kv) in k.iter().enumerate() {
                ss += tmp[(ymin + j - r0) * cw * 3 + x] as i32 * kv;
            }
            *d = clip8(ss);
        }
    }
    out
}

/// Python's floor division for the crop offset (negative when padding).
fn floor_half(diff: i64) -> i64 {
    diff.div_euclid(2)
}

impl Preprocess {
    /// Check the sizes; `patch` is the ViT's patch size.
    pub fn validate(&self, patch: usize) -> Result<()> {
        if let Some(s) = self.shortest_edge {
            if s == 0 || s > MAX_SIDE {
                return Err(Error::invalid(
                    "shortest_edge",
                    format!("an integer in [1, {MAX_SIDE}] or None"),
                    s,
                ));
            }
        }
        if let Some([ch, cw]) = self.crop {
            for v in [ch, cw] {
                if v == 0 || v > MAX_SIDE || !v.is_multiple_of(patch) {
                    return Err(Error::invalid(
                        "crop_size",
                        format!("a multiple of the patch size {patch} in [1, {MAX_SIDE}] or None"),
                        format!("({ch}, {cw})"),
                    ));
                }
            }
        }
        for (name, v) in [("image_mean", &self.mean), ("image_std", &self.std)] {
            if v.iter().any(|x| !x.is_finite())
                || (name == "image_std" && v.iter().any(|x| *x <= 0.0))
            {
                return Err(Error::invalid(
                    name,
                    "finite values (std > 0)",
                    format!("{v:?}"),
                ));
            }
        }
        Ok(())
    }

    /// The (height, width) of the resized image (before cropping).
    pub fn resized_size(&self, h: usize, w: usize) -> (usize, usize) {
        match self.shortest_edge {
            None => (h, w),
            Some(s) => {
                let (short, long) = if w <= h { (w, h) } else { (h, w) };
                // transformers: int(size * long / short), in double precision.
                let new_long = (s as f64 * long as f64 / short as f64) as usize;
                if w <= h {
                    (new_long, s)
                } else {
                    (s, new_long)
                }
            }
        }
    }

    /// The (height, width) of the ViT input for an `h x w` image.
    pub fn output_size(&self, h: usize, w: usize, patch: usize) -> (usize, usize) {
        match self.crop {
            Some([ch, cw]) => (ch, cw),
            None => {
                let (rh, rw) = self.resized_size(h, w);
                let round = |v: usize| ((v as f64 / patch as f64).round() as usize).max(1) * patch;
                (round(rh), round(rw))
            }
        }
    }

    /// Preprocess one (h, w, 3) uint8 image into (3, oh, ow) normalised f32.
    pub fn run(&self, img: &[u8], h: usize, w: usize, patch: usize, out: &mut [f32]) {
        let (rh, rw) = self.resized_size(h, w);
        let (oh, ow) = self.output_size(h, w, patch);
        let (pixels, top, left, rh, rw) = match self.crop {
            Some([ch, cw]) => {
                let top = floor_half(rh as i64 - ch as i64);
                let left = floor_half(rw as i64 - cw as i64);
                let r0 = top.max(0) as usize;
                let r1 = ((top + ch as i64).min(rh as i64)).max(r0 as i64) as usize;
                let c0 = left.max(0) as usize;
                let c1 = ((left + cw as i64).min(rw as i64)).max(c0 as i64) as usize;
                let px = resize_window(img, h, w, rh, rw, r0..r1, c0..c1);
                (px, top.min(0), left.min(0), r1 - r0, c1 - c0)
            }
            None => {
                // No crop: one resize straight to a multiple of the patch size.
                let px = resize_window(img, h, w, oh, ow, 0..oh, 0..ow);
                (px, 0, 0, oh, ow)
            }
        };
        // `pixels` is the visible window; output (y, x) reads window
        // (y + top, x + left) where top/left are <= 0 (zero padding).
        let plane = oh * ow;
        for c in 0..3 {
            let scale = 1.0 / (255.0 * self.std[c]);
            let zero = -self.mean[c] / self.std[c];
            let dst = &mut out[c * plane..(c + 1) * plane];
            for y in 0..oh {
                let sy = y as i64 + top;
                for x in 0..ow {
                    let sx = x as i64 + left;
                    dst[y * ow + x] =
                        if sy >= 0 && (sy as usize) < rh && sx >= 0 && (sx as usize) < rw {
                            let v = pixels[((sy as usize) * rw + sx as usize) * 3 + c] as f32;
                            v * scale + zero
                        } else {
                            zero
                        };
                }
            }
        }
    }

    /// The resized and cropped uint8 image (oh, ow, 3), before normalisation
    /// (for tests and inspection).
    pub fn run_u8(&self, img: &[u8], h: usize, w: usize, patch: usize) -> (Vec<u8>, usize, usize) {
        let (oh, ow) = self.output_size(h, w, patch);
        let mut f = vec![0.0f32; 3 * oh * ow];
        let unit = Preprocess {
            mean: [0.0; 3],
            std: [1.0 / 255.0; 3],
            ..self.clone()
        };
        unit.run(img, h, w, patch, &mut f);
        let plane = oh * ow;
        let mut out = vec![0u8; plane * 3];
        for i in 0..plane {
            for c in 0..3 {
                out[i * 3 + c] = f[c * plane + i].round().clamp(0.0, 255.0) as u8;
            }
        }
        (out, oh, ow)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coefficients_sum_to_one_in_fixed_point() {
        for (i, o) in [(480, 256), (256, 256), (100, 333), (7, 3)] {
            let c = coeffs(i, o);
            for x in 0..o {
                let s: i32 = c.weights[x * c.ksize..(x + 1) * c.ksize].iter().sum();
                assert!(
                    (s - (1 << PRECISION_BITS)).abs() <= c.ksize as i32,
                    "{i}->{o}: {s}"
                );
            }
        }
    }

    #[test]
    fn constant_image_stays_constant() {
        let img = vec![77u8; 50 * 31 * 3];
        let p = Preprocess {
            shortest_edge: Some(20),
            crop: Some([14, 14]),
            ..Preprocess::default()
        };
        let (out, oh, ow) = p.run_u8(&img, 50, 31, 14);
        assert_eq!((oh, ow), (14, 14));
        assert!(out.iter().all(|&v| v == 77));
    }

    #[test]
    fn crop_larger_than_image_pads_with_zeros() {
        let img = vec![200u8; 4 * 4 * 3];
        let p = Preprocess {
            shortest_edge: None,
            crop: Some([7, 7]),
            ..Preprocess::default()
        };
        let (out, _, _) = p.run_u8(&img, 4, 4, 7);
        // top = floor((4 - 7) / 2) = -2: rows 0-1 and 6 are padding.
        let row = |y: usize| &out[y * 7 * 3..(y + 1) * 7 * 3];
        assert!(row(0).iter().all(|&v| v == 0) && row(6).iter().all(|&v| v == 0));
        assert_eq!(row(2)[2 * 3], 200);
        assert_eq!(row(2)[0], 0);
    }
}

//! A compact, versioned binary encoding of an [`Accumulator`] (for pickling and
//! for sending shards between processes). Decoding is strict: truncated or
//! corrupt bytes are an `InvalidArgument` error naming `state`, never a panic,
//! and so are well-formed bytes that no accumulator could hold (undefined flag
//! bits, negative error sums, counts beyond [`MAX_FRAMES`], inconsistent
//! flags, unordered positions).
//!
//! Version 2 adds frame positions (`FstarFrames::Positioned`); version 1 bytes
//! (no positions) are still read.

use std::collections::BTreeMap;

use super::exact::ExactSum;
use super::{Accumulator, Config, EpisodeState, FstarFrames, MAX_FRAMES};
use crate::error::{Error, Result};

const MAGIC: &[u8; 4] = b"ZTMA";
const VERSION: u32 = 2;

const WRENCH_SEEN: u8 = 1;
const DEFORMATION_SEEN: u8 = 2;
const FSTAR_SEEN: u8 = 4;
const CONTACT_SEEN: u8 = 8;
const HAS_REFERENCE: u8 = 16;
/// Version 2: the F* frames carry positions (and `CONTACT_SEEN` means a first
/// contact position follows).
const POSITIONED: u8 = 32;

fn put_sum(out: &mut Vec<u8>, s: &ExactSum) {
    out.extend((s.partials().len() as u32).to_le_bytes());
    for p in s.partials() {
        out.extend(p.to_le_bytes());
    }
}

impl Accumulator {
    /// Serialise the whole state (settings and every episode) to bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        out.extend(MAGIC);
        out.extend(VERSION.to_le_bytes());
        match self.config.deformation_scale {
            None => out.push(0),
            Some(s) => {
                out.push(1);
                s.iter().for_each(|v| out.extend(v.to_le_bytes()));
            }
        }
        out.extend(self.config.contact_threshold.to_le_bytes());
        out.extend((self.episodes.len() as u64).to_le_bytes());
        for (id, s) in &self.episodes {
            out.extend(id.to_le_bytes());
            let (positioned, contact) = match &s.fstar {
                None => (false, false),
                Some(f) => (
                    matches!(f, FstarFrames::Positioned { .. }),
                    f.contact_seen(),
                ),
            };
            let flags = [
                (s.wrench_seen, WRENCH_SEEN),
                (s.deformation_seen, DEFORMATION_SEEN),
                (s.fstar.is_some(), FSTAR_SEEN),
                (contact, CONTACT_SEEN),
                (s.reference.is_some(), HAS_REFERENCE),
                (positioned, POSITIONED),
            ]
            .iter()
            .filter(|(on, _)| *on)
            .fold(0u8, |f, (_, bit)| f | bit);
            out.push(flags);
            out.extend(s.reference.unwrap_or(0.0).to_le_bytes());
            out.extend(s.wrench_frames.to_le_bytes());
            s.wrench.iter().for_each(|w| put_sum(&mut out, w));
            out.extend(s.deformation_frames.to_le_bytes());
            put_sum(&mut out, &s.deformation);
            match &s.fstar {
                None => out.extend(0u64.to_le_bytes()),
                Some(FstarFrames::Sequential { preds, .. }) => {
                    out.extend((preds.len() as u64).to_le_bytes());
                    preds.iter().for_each(|v| out.extend(v.to_le_bytes()));
                }
                Some(FstarFrames::Positioned {
                    preds,
                    first_contact,
                }) => {
                    if let Some(c) = first_contact {
                        out.extend(c.to_le_bytes());
                    }
                    out.extend((preds.len() as u64).to_le_bytes());
                    for (pos, v) in preds {
                        out.extend(pos.to_le_bytes());
                        out.extend(v.to_le_bytes());
                    }
                }
            }
        }
        out
    }

    /// Rebuild an accumulator from [`Accumulator::to_bytes`] output.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let mut r = Reader { bytes, pos: 0 };
        if r.take(4)? != MAGIC {
            return Err(corrupt("not a serialised metrics accumulator"));
        }
        let version = r.u32()?;
        if version != VERSION && version != 1 {
            return Err(Error::invalid(
                "state",
                format!("format version 1 or {VERSION}"),
                format!("version {version}"),
            ));
        }
        let known = if version == 1 {
            WRENCH_SEEN | DEFORMATION_SEEN | FSTAR_SEEN | CONTACT_SEEN | HAS_REFERENCE
        } else {
            WRENCH_SEEN | DEFORMATION_SEEN | FSTAR_SEEN | CONTACT_SEEN | HAS_REFERENCE | POSITIONED
        };
        let deformation_scale = match r.take(1)?[0] {
            0 => None,
            1 => Some([r.f32()?, r.f32()?, r.f32()?]),
            _ => return Err(corrupt("a bad scale flag")),
        };
        let config = Config {
            deformation_scale,
            contact_threshold: r.f32()?,
        };
        config.validate().map_err(|_| corrupt("invalid settings"))?;
        let n = r.u64()?;
        let mut episodes = BTreeMap::new();
        let mut last: Option<i64> = None;
        for _ in 0..n {
            let id = r.i64()?;
            if last.is_some_and(|l| l >= id) {
                return Err(corrupt("episode ids out of order"));
            }
            last = Some(id);
            let flags = r.take(1)?[0];
            if flags & !known != 0 {
                return Err(corrupt(&format!(
                    "undefined flag bits {:#04x}",
                    flags & !known
                )));
            }
            let on = |bit: u8| flags & bit != 0;
            if !on(FSTAR_SEEN) && (on(CONTACT_SEEN) || on(HAS_REFERENCE) || on(POSITIONED)) {
                return Err(corrupt("F* flags without F* input"));
            }
            let reference = r.f32()?;
            if !on(HAS_REFERENCE) && reference.to_bits() != 0 {
                return Err(corrupt("a reference value without its flag"));
            }
            let reference = on(HAS_REFERENCE).then_some(reference);
            if reference.is_some_and(|v| !v.is_finite()) {
                return Err(corrupt("a non-finite reference"));
            }
            let (wrench_frames, wrench) = (
                r.u64()?,
                [r.sum()?, r.sum()?, r.sum()?, r.sum()?, r.sum()?, r.sum()?],
            );
            check_metric(on(WRENCH_SEEN), wrench_frames, &wrench, "wrench")?;
            let (deformation_frames, deformation) = (r.u64()?, r.sum()?);
            check_metric(
                on(DEFORMATION_SEEN),
                deformation_frames,
                std::slice::from_ref(&deformation),
                "deformation",
            )?;
            let fstar = if on(POSITIONED) {
                let first_contact = if on(CONTACT_SEEN) {
                    Some(r.i64()?)
                } else {
                    None
                };
                let m = r.count(12)?;
                let mut preds = Vec::with_capacity(m);
                for _ in 0..m {
                    preds.push((r.i64()?, r.prediction()?));
                }
                if preds.windows(2).any(|w| w[0].0 >= w[1].0) {
                    return Err(corrupt("frame positions not strictly increasing"));
                }
                if let (Some(c), Some(p)) = (first_contact, preds.last()) {
                    if p.0 >= c {
                        return Err(corrupt("an eligible frame at or after contact"));
                    }
                }
                Some(FstarFrames::Positioned {
                    preds,
                    first_contact,
                })
            } else {
                let m = r.count(4)?;
                let preds = (0..m).map(|_| r.prediction()).collect::<Result<Vec<_>>>()?;
                if !on(FSTAR_SEEN) && !preds.is_empty() {
                    return Err(corrupt("F* predictions without F* input"));
                }
                on(FSTAR_SEEN).then_some(FstarFrames::Sequential {
                    preds,
                    contact_seen: on(CONTACT_SEEN),
                })
            };
            let s = EpisodeState {
                wrench_seen: on(WRENCH_SEEN),
                wrench,
                wrench_frames,
                deformation_seen: on(DEFORMATION_SEEN),
                deformation,
                deformation_frames,
                fstar,
                reference,
            };
            episodes.insert(id, s);
        }
        if r.remaining() != 0 {
            return Err(corrupt("trailing bytes"));
        }
        Ok(Accumulator { config, episodes })
    }
}

/// A metric's frame count and error sums must be what some data gives: no
/// count or sum without the metric, at most [`MAX_FRAMES`] frames, finite
/// non-negative sums, zero sums for zero frames.
fn check_metric(seen: bool, frames: u64, sums: &[ExactSum], what: &str) -> Result<()> {
    if frames > MAX_FRAMES {
        return Err(corrupt(&format!(
            "a {what} frame count of {frames} (at most {MAX_FRAMES})"
        )));
    }
    for s in sums {
        let v = s.value();
        if !(v.is_finite() && v >= 0.0) {
            return Err(corrupt(&format!(
                "a {what} error sum of {v} (finite, >= 0)"
            )));
        }
        if (frames == 0 || !seen) && v != 0.0 {
            return Err(corrupt(&format!("a {what} error sum without frames")));
        }
    }
    if !seen && frames != 0 {
        return Err(corrupt(&format!("{what} frames without {what} input")));
    }
    Ok(())
}

fn corrupt(found: &str) -> Error {
    Error::invalid(
        "state",
        "bytes from MetricsAccumulator serialisation",
        found,
    )
}

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn remaining(&self) -> usize {
        self.bytes.len() - self.pos
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        if n > self.remaining() {
            return Err(corrupt("truncated data"));
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N]> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }

    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.array()?))
    }
    fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.array()?))
    }
    fn i64(&mut self) -> Result<i64> {
        Ok(i64::from_le_bytes(self.array()?))
    }
    fn f32(&mut self) -> Result<f32> {
        Ok(f32::from_le_bytes(self.array()?))
    }

    /// A count of items of `size` bytes each that must fit in the rest.
    fn count(&mut self, size: usize) -> Result<usize> {
        let m = self.u64()?;
        if m > (self.remaining() / size) as u64 {
            return Err(corrupt("truncated data"));
        }
        Ok(m as usize)
    }

    /// One finite F* prediction.
    fn prediction(&mut self) -> Result<f32> {
        let v = self.f32()?;
        if !v.is_finite() {
            return Err(corrupt("a non-finite prediction"));
        }
        Ok(v)
    }

    fn sum(&mut self) -> Result<ExactSum> {
        let k = self.u32()? as usize;
        if k > self.remaining() / 8 {
            return Err(corrupt("truncated data"));
        }
        let mut partials = Vec::with_capacity(k);
        for _ in 0..k {
            let v = f64::from_le_bytes(self.array()?);
            if !v.is_finite() {
                return Err(corrupt("a non-finite partial sum"));
            }
            partials.push(v);
        }
        Ok(ExactSum::from_partials(&partials))
    }
}

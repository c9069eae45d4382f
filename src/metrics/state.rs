//! A compact, versioned binary encoding of an [`Accumulator`] (for pickling and
//! for sending shards between processes). Decoding is strict: truncated or
//! corrupt bytes are an `InvalidArgument` error naming `state`, never a panic.

use std::collections::BTreeMap;

use super::exact::ExactSum;
use super::{Accumulator, Config, EpisodeState};
use crate::error::{Error, Result};

const MAGIC: &[u8; 4] = b"ZTMA";
const VERSION: u32 = 1;

const WRENCH_SEEN: u8 = 1;
const DEFORMATION_SEEN: u8 = 2;
const FSTAR_SEEN: u8 = 4;
const CONTACT_SEEN: u8 = 8;
const HAS_REFERENCE: u8 = 16;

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
            let flags = [
                (s.wrench_seen, WRENCH_SEEN),
                (s.deformation_seen, DEFORMATION_SEEN),
                (s.fstar_seen, FSTAR_SEEN),
                (s.contact_seen, CONTACT_SEEN),
                (s.reference.is_some(), HAS_REFERENCE),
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
            out.extend((s.fstar_preds.len() as u64).to_le_bytes());
            s.fstar_preds
                .iter()
                .for_each(|v| out.extend(v.to_le_bytes()));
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
        if version != VERSION {
            return Err(Error::invalid(
                "state",
                format!("format version {VERSION}"),
                format!("version {version}"),
            ));
        }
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
            let reference = r.f32()?;
            let mut s = EpisodeState {
                wrench_seen: flags & WRENCH_SEEN != 0,
                deformation_seen: flags & DEFORMATION_SEEN != 0,
                fstar_seen: flags & FSTAR_SEEN != 0,
                contact_seen: flags & CONTACT_SEEN != 0,
                reference: (flags & HAS_REFERENCE != 0).then_some(reference),
                ..EpisodeState::default()
            };
            if s.reference.is_some_and(|v| !v.is_finite()) {
                return Err(corrupt("a non-finite reference"));
            }
            s.wrench_frames = r.u64()?;
            for c in 0..6 {
                s.wrench[c] = r.sum()?;
            }
            s.deformation_frames = r.u64()?;
            s.deformation = r.sum()?;
            let m = r.u64()? as usize;
            if m > r.remaining() / 4 {
                return Err(corrupt("truncated data"));
            }
            s.fstar_preds = (0..m).map(|_| r.f32()).collect::<Result<_>>()?;
            if s.fstar_preds.iter().any(|v| !v.is_finite()) {
                return Err(corrupt("a non-finite prediction"));
            }
            episodes.insert(id, s);
        }
        if r.remaining() != 0 {
            return Err(corrupt("trailing bytes"));
        }
        Ok(Accumulator { config, episodes })
    }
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

//! AMX-BF16 GEMM: 32 x 32 output blocks in four fp32 tiles (`tmm0..3`), two
//! `A` tiles (`tmm4, 5`: 16 rows x 32 bf16) and two `B` tiles (`tmm6, 7`: 16
//! input pairs x 16 columns, VNNI order), `tdpbf16ps` per 32 inputs.
//!
//! The tile instructions are written with `asm!` (the AMX intrinsics are not
//! stable). Linux hands out the tile data state only after
//! `arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`, requested once per
//! process in [`available`].

use std::sync::OnceLock;

use super::Gemm;

/// Whether the CPU has AMX-TILE and AMX-BF16, the OS grants the tile state to
/// this process, and the AVX-512 parts used around the tiles are present.
pub fn available() -> bool {
    static ENABLED: OnceLock<bool> = OnceLock::new();
    *ENABLED.get_or_init(imp::enable)
}

#[cfg(target_arch = "x86_64")]
pub(crate) use imp::{block_32x32, gemm_bf16, gemm_tiled, TileState};

/// Where the tiled AMX product (`imp::gemm_tiled`) writes its result.
pub(crate) enum TiledStore<'a> {
    /// `out[i, j] = c + bias (+ out[i, j])`, rows `0..m` of stride `ldc`.
    F32 {
        out: &'a mut [f32],
        ldc: usize,
        accumulate: bool,
    },
    /// `act(c + bias)` rounded to bf16, in the tile layout of
    /// [`crate::kernels::Tiled`] (`round_up(m, 32)` x `round_up(n, 32)`);
    /// padded rows and columns are written as zero.
    Act {
        out: &'a mut [u16],
        act: &'a dyn Fn(&mut [f32]),
    },
}

#[cfg(not(target_arch = "x86_64"))]
mod imp {
    use super::Gemm;
    pub fn enable() -> bool {
        false
    }
    pub unsafe fn gemm_bf16(_: &[u16], _: &[u16], _: usize, _: usize, _: Gemm<'_>, _: &mut [f32]) {
        unreachable!("AMX is x86-64 only")
    }
}

#[cfg(not(target_arch = "x86_64"))]
pub(crate) use imp::gemm_bf16;

#[cfg(target_arch = "x86_64")]
mod imp {
    use super::super::avx512::{bf16_available, store_row};
    use super::super::pack::{KB, NR};
    use super::{Gemm, TiledStore};
    use std::arch::asm;
    use std::arch::x86_64::*;

    const ARCH_REQ_XCOMP_PERM: u64 = 0x1023;
    const XFEATURE_XTILEDATA: u64 = 18;
    const SYS_ARCH_PRCTL: u64 = 158;

    /// CPU support (CPUID leaf 7: EDX bit 24 AMX-TILE, bit 22 AMX-BF16), then
    /// the kernel's permission for the tile data.
    pub fn enable() -> bool {
        if !bf16_available() {
            return false;
        }
        // Leaf 0 gives the highest supported leaf, checked before leaf 7.
        let max_leaf = __cpuid(0).eax;
        let edx7 = if max_leaf >= 7 {
            __cpuid_count(7, 0).edx
        } else {
            0
        };
        let tile = edx7 & (1 << 24) != 0;
        let bf16 = edx7 & (1 << 22) != 0;
        if max_leaf < 7 || !tile || !bf16 {
            return false;
        }
        if !cfg!(target_os = "linux") {
            return false;
        }
        let ret: i64;
        // SAFETY: the `arch_prctl` system call with ARCH_REQ_XCOMP_PERM only
        // changes this process's permitted XSAVE features; it reads no memory.
        // `syscall` clobbers rcx and r11, declared below.
        unsafe {
            asm!(
                "syscall",
                inlateout("rax") SYS_ARCH_PRCTL as i64 => ret,
                in("rdi") ARCH_REQ_XCOMP_PERM,
                in("rsi") XFEATURE_XTILEDATA,
                lateout("rcx") _,
                lateout("r11") _,
                options(nostack),
            );
        }
        ret == 0
    }

    /// The tile configuration (palette 1): eight tiles of 16 rows x 64 bytes.
    #[repr(C, align(64))]
    struct TileConfig {
        palette: u8,
        start_row: u8,
        reserved: [u8; 14],
        colsb: [u16; 16],
        rows: [u8; 16],
    }

    impl TileConfig {
        fn new() -> TileConfig {
            let mut c = TileConfig {
                palette: 1,
                start_row: 0,
                reserved: [0; 14],
                colsb: [0; 16],
                rows: [0; 16],
            };
            for t in 0..8 {
                c.colsb[t] = 64;
                c.rows[t] = 16;
            }
            c
        }
    }

    /// The tile state for one run of products: configured (eight tiles of 16
    /// rows x 64 bytes) on creation, released on drop.
    pub(crate) struct TileState(());

    impl TileState {
        /// Configures the tiles.
        ///
        /// # Safety
        /// AMX enabled for this process ([`super::available`]).
        pub(crate) unsafe fn new() -> TileState {
            let cfg = TileConfig::new();
            // SAFETY: `cfg` is a valid palette-1 configuration (8 tiles of 16
            // rows x 64 bytes, within palette 1's limits), 64-byte aligned.
            unsafe { asm!("ldtilecfg [{}]", in(reg) &cfg, options(nostack, readonly)) };
            TileState(())
        }
    }

    impl Drop for TileState {
        fn drop(&mut self) {
            // SAFETY: releases the tile state configured in `new` (no operands).
            unsafe { asm!("tilerelease", options(nostack, nomem)) };
        }
    }

    /// Zero the four C tiles `tmm0..3`.
    ///
    /// # Safety
    /// A live [`TileState`].
    #[inline(always)]
    unsafe fn c_zero() {
        // SAFETY: register-only tile instructions on configured tiles.
        unsafe {
            asm!(
                "tilezero tmm0",
                "tilezero tmm1",
                "tilezero tmm2",
                "tilezero tmm3",
                options(nostack, nomem)
            )
        };
    }

    /// Load (`LOAD`) or store the four C tiles of a 32 x 32 fp32 block at `c`
    /// (rows `stride` bytes apart): `tmm0` rows 0..16 x columns 0..16, `tmm1`
    /// columns 16..32, `tmm2`, `tmm3` rows 16..32.
    ///
    /// # Safety
    /// A live [`TileState`]; `c` rows `0..32` readable (and writable when
    /// storing) for 128 bytes.
    #[inline(always)]
    unsafe fn c_tiles<const LOAD: bool>(c: *mut f32, stride: usize) {
        // SAFETY: the caller's contract: each tile touches 16 rows of 64
        // bytes inside the block.
        unsafe {
            let c1 = c.cast::<u8>().add(16 * stride).cast::<f32>();
            if LOAD {
                asm!(
                    "tileloadd tmm0, [{c0} + {s} * 1]",
                    "tileloadd tmm1, [{c1} + {s} * 1]",
                    "tileloadd tmm2, [{c2} + {s} * 1]",
                    "tileloadd tmm3, [{c3} + {s} * 1]",
                    c0 = in(reg) c,
                    c1 = in(reg) c.add(16),
                    c2 = in(reg) c1,
                    c3 = in(reg) c1.add(16),
                    s = in(reg) stride,
                    options(nostack, readonly)
                );
            } else {
                asm!(
                    "tilestored [{c0} + {s} * 1], tmm0",
                    "tilestored [{c1} + {s} * 1], tmm1",
                    "tilestored [{c2} + {s} * 1], tmm2",
                    "tilestored [{c3} + {s} * 1], tmm3",
                    c0 = in(reg) c,
                    c1 = in(reg) c.add(16),
                    c2 = in(reg) c1,
                    c3 = in(reg) c1.add(16),
                    s = in(reg) stride,
                    options(nostack)
                );
            }
        }
    }

    /// One 32 x 32 fp32 block `c = a b` on the configured tiles: `a` is 32 rows
    /// of bf16 (`a_stride` bytes apart) read 32 inputs (64 bytes) per step; `b0`
    /// and `b1` are the two 16-column `B` panels, one 1 KiB tile (16 input
    /// pairs x 16 columns, VNNI order) per step; `c` receives the 32 x 32
    /// result, rows `c_stride` bytes apart.
    ///
    /// # Safety
    /// A live [`TileState`]; for every step `s < steps`, `a` rows `0..32` are
    /// readable at byte columns `64 s .. 64 s + 64`, and `b0`, `b1` hold
    /// `steps` KiB; `c` rows `0..32` are writable for 128 bytes.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(crate) unsafe fn block_32x32(
        _tiles: &TileState,
        a: *const u8,
        a_stride: usize,
        b0: *const u8,
        b1: *const u8,
        steps: usize,
        c: *mut f32,
        c_stride: usize,
    ) {
        // SAFETY: the caller's contract above: every load reads 16 rows of 64
        // bytes inside `a` (rows 0..16, 16..32) or inside one KiB of `b0`,
        // `b1`; the stores write 16 rows of 64 bytes into `c`.
        unsafe {
            c_zero();
            let a1 = a.add(16 * a_stride);
            for s in 0..steps {
                asm!(
                    "tileloadd tmm4, [{a0} + {sa} * 1]",
                    "tileloadd tmm5, [{a1} + {sa} * 1]",
                    "tileloadd tmm6, [{b0} + {sb} * 1]",
                    "tileloadd tmm7, [{b1} + {sb} * 1]",
                    "tdpbf16ps tmm0, tmm4, tmm6",
                    "tdpbf16ps tmm1, tmm4, tmm7",
                    "tdpbf16ps tmm2, tmm5, tmm6",
                    "tdpbf16ps tmm3, tmm5, tmm7",
                    a0 = in(reg) a.add(s * 64),
                    a1 = in(reg) a1.add(s * 64),
                    b0 = in(reg) b0.add(s * 1024),
                    b1 = in(reg) b1.add(s * 1024),
                    sa = in(reg) a_stride,
                    sb = in(reg) 64usize,
                    options(nostack, readonly)
                );
            }
            c_tiles::<false>(c, c_stride);
        }
    }

    /// One 32 x 32 fp32 block, row-major (as [`block_32x32`] stores it).
    #[repr(C, align(64))]
    struct CBlock([f32; 32 * 32]);

    /// bf16 product with AMX. `a`: `round_up(m, 32)` rows of `kp` bf16 (zero
    /// padded); `panels`: the packed weight (`round_up(n, 32)` x `kp`).
    ///
    /// # Safety
    /// AMX enabled for this process ([`super::available`]) and AVX-512F/BW/BF16
    /// present; `kp % 32 == 0`; `a.len() >= round_up(m, 32) * kp`;
    /// `panels.len() == round_up(n, 32) * kp`; `g` checked against `n`, `out`.
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    pub unsafe fn gemm_bf16(
        panels: &[u16],
        a: &[u16],
        kp: usize,
        n: usize,
        g: Gemm<'_>,
        out: &mut [f32],
    ) {
        let m = g.m;
        let mp = m.div_ceil(32) * 32;
        assert!(kp.is_multiple_of(KB) && a.len() >= mp * kp);
        assert_eq!(panels.len(), n.div_ceil(NR) * NR * kp);
        let mut c = CBlock([0.0; 32 * 32]);
        let steps = kp / KB;
        // SAFETY: AMX is enabled (the caller's contract).
        let tiles = unsafe { TileState::new() };
        for ib in (0..mp).step_by(32) {
            for jb in (0..n).step_by(NR) {
                // SAFETY: `A` rows `ib..ib + 32 <= mp` of `2 kp` bytes, read at
                // byte columns `64 s .. 64 s + 64 <= 2 kp`; `B` tiles `s` of
                // panels `jb / 16` and `jb / 16 + 1` (both exist, the columns
                // being padded to 32); the result goes to `c` (32 rows of 128
                // bytes).
                unsafe {
                    let b0 = panels.as_ptr().add((jb / 16) * kp * 16);
                    block_32x32(
                        &tiles,
                        a.as_ptr().add(ib * kp).cast(),
                        kp * 2,
                        b0.cast(),
                        b0.add(kp * 16).cast(),
                        steps,
                        c.0.as_mut_ptr(),
                        128,
                    );
                }
                let cols = (n - jb).min(NR);
                for r in 0..32 {
                    let row = ib + r;
                    if row >= m {
                        break;
                    }
                    // SAFETY: `c` holds 4 x 256 values; `row < m` and
                    // `jb + cols <= n`, so the output row segment is inside
                    // `out` (checked by `gemm`), and `bias` has `n` values.
                    unsafe {
                        let acc = [
                            _mm512_loadu_ps(c.0.as_ptr().add(r * 32)),
                            _mm512_loadu_ps(c.0.as_ptr().add(r * 32 + 16)),
                        ];
                        let bias = g.bias.map_or(std::ptr::null(), |b| b.as_ptr().add(jb));
                        store_row(
                            acc,
                            out.as_mut_ptr().add(row * g.ldc + jb),
                            cols,
                            g.alpha,
                            bias,
                            g.accumulate,
                        );
                    }
                }
            }
        }
        drop(tiles);
    }

    /// Steps (32 inputs each) summed in the C tiles before they go through
    /// memory (a 32 x 32 block in L1) in [`gemm_tiled`]: 1536 inputs, all of
    /// ViT-S/B's products in one pass.
    const PASS_STEPS: usize = 48;

    /// One 32 x 32 fp32 block `c (+)= a b` over `steps` steps, `a` in the tile
    /// layout (per step one 2 KiB block: 32 rows of 64 bytes), `b0`, `b1` one
    /// KiB tile per step, `c` row-major with rows 128 bytes apart; `c` is read
    /// first when `load`, else the sum starts at zero. The `B` tiles at the
    /// same steps of `next` (the next block's panels) are prefetched into L1
    /// as the block runs: tile loads from L2 measured about 1.15x slower per
    /// encoder than from L1.
    ///
    /// # Safety
    /// A live [`TileState`]; `a` readable for `steps` x 2 KiB (steps 2 KiB
    /// apart), `b0`, `b1` for `steps` KiB; `c` readable and writable for
    /// 32 x 128 bytes. (`next` is only prefetched, never dereferenced.)
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn block_tiled(
        _tiles: &TileState,
        a: *const u8,
        b0: *const u8,
        b1: *const u8,
        steps: usize,
        c: *mut f32,
        load: bool,
        next: (*const u8, *const u8),
    ) {
        // SAFETY: the caller's contract: every tile load or store touches 16
        // rows of 64 bytes inside the ranges above.
        unsafe {
            if load {
                c_tiles::<true>(c, 128);
            } else {
                c_zero();
            }
            for s in 0..steps {
                let a0 = a.add(s * 2048);
                // The next block's `B` tiles of this step, into L1.
                for l in 0..16 {
                    _mm_prefetch::<_MM_HINT_T0>(next.0.wrapping_add(s * 1024 + l * 64).cast());
                    _mm_prefetch::<_MM_HINT_T0>(next.1.wrapping_add(s * 1024 + l * 64).cast());
                }
                asm!(
                    "tileloadd tmm4, [{a0} + {sa} * 1]",
                    "tileloadd tmm6, [{b0} + {sa} * 1]",
                    "tileloadd tmm7, [{b1} + {sa} * 1]",
                    "tdpbf16ps tmm0, tmm4, tmm6",
                    "tileloadd tmm5, [{a1} + {sa} * 1]",
                    "tdpbf16ps tmm1, tmm4, tmm7",
                    "tdpbf16ps tmm2, tmm5, tmm6",
                    "tdpbf16ps tmm3, tmm5, tmm7",
                    a0 = in(reg) a0,
                    a1 = in(reg) a0.add(1024),
                    b0 = in(reg) b0.add(s * 1024),
                    b1 = in(reg) b1.add(s * 1024),
                    sa = in(reg) 64usize,
                    options(nostack, readonly)
                );
            }
            c_tiles::<false>(c, 128);
        }
    }

    /// `C = A W^T + bias` on AMX with `A` in the tile layout: `mp / 32` row
    /// blocks of `kp / 32` blocks of 32 x 32 bf16 (2 KiB each, row-major
    /// inside), `panels` the packed weight (`round_up(n, 32)` x `kp`). Per
    /// row block (in L1 for up to 384 inputs) and 32-column strip, the sums
    /// stay in the four C tiles for [`PASS_STEPS`] steps at a time (passes
    /// beyond the first reload them from an L1 block), then the block is
    /// stored as `store` says, for rows `0..m` (zero rows `m..mp` in the tile
    /// layout).
    ///
    /// On this class of CPU a tile load costs about three `tdpbf16ps`
    /// (measured: 4 loads ~66 ns, 4 products ~21 ns), so the four loads per
    /// four products of the 2 x 2 block bound the product, whatever the loop
    /// order; row blocks outside measured 5-9% faster than column strips
    /// outside over the ViT-S encoder.
    ///
    /// # Safety
    /// AMX enabled for this process and AVX-512F/BW/BF16 present;
    /// `mp % 32 == 0`, `kp % 32 == 0`, `m <= mp`; `a.len() >= mp * kp`;
    /// `panels.len() == round_up(n, 32) * kp`; `bias` has `n` values; an
    /// `F32` output holds `m` rows of stride `ldc >= n`, an `Act` output
    /// `mp * round_up(n, 32)` values.
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn gemm_tiled(
        panels: &[u16],
        a: &[u16],
        mp: usize,
        kp: usize,
        m: usize,
        n: usize,
        bias: Option<&[f32]>,
        mut store: TiledStore<'_>,
    ) {
        let np = n.div_ceil(NR) * NR;
        assert!(mp.is_multiple_of(32) && kp.is_multiple_of(KB) && m <= mp);
        assert!(a.len() >= mp * kp && panels.len() == np * kp);
        assert!(bias.is_none_or(|b| b.len() == n));
        match &store {
            TiledStore::F32 { out, ldc, .. } => {
                assert!(*ldc >= n && (m == 0 || out.len() >= (m - 1) * ldc + n))
            }
            TiledStore::Act { out, .. } => assert!(out.len() >= mp * np),
        }
        let steps = kp / KB;
        let blocks = mp / 32;
        let out_blocks = np / 32;
        // The store of the 32 x 32 sums `c` of row block `rb`, columns `jb..`.
        let mut finish = |rb: usize, jb: usize, c: &mut [f32]| {
            let cols = (n - jb).min(NR);
            let bias = bias.map(|b| &b[jb..jb + cols]);
            let live = m.saturating_sub(rb * 32).min(32);
            match &mut store {
                TiledStore::F32 {
                    out,
                    ldc,
                    accumulate,
                } => {
                    for (r, c) in c.chunks_exact(32).take(live).enumerate() {
                        let row = rb * 32 + r;
                        // SAFETY: `row < m` and `jb + cols <= n <= ldc`, so
                        // the row segment is inside `out` (asserted); `c`
                        // holds 32 values, `bias` `cols`.
                        unsafe {
                            let acc = [
                                _mm512_loadu_ps(c.as_ptr()),
                                _mm512_loadu_ps(c.as_ptr().add(16)),
                            ];
                            store_row(
                                acc,
                                out.as_mut_ptr().add(row * *ldc + jb),
                                cols,
                                1.0,
                                bias.map_or(std::ptr::null(), |b| b.as_ptr()),
                                *accumulate,
                            );
                        }
                    }
                }
                TiledStore::Act { out, act } => {
                    if let Some(b) = bias {
                        for row in c.chunks_exact_mut(32).take(live) {
                            row.iter_mut().zip(b).for_each(|(v, b)| *v += b);
                        }
                    }
                    act(&mut c[..live * 32]);
                    let dst = &mut out[(rb * out_blocks + jb / 32) * 1024..][..1024];
                    let mask: __mmask32 = if cols == 32 {
                        u32::MAX
                    } else {
                        (1u32 << cols) - 1
                    };
                    for (r, (src, dst)) in
                        c.chunks_exact(32).zip(dst.chunks_exact_mut(32)).enumerate()
                    {
                        if r >= live {
                            dst.fill(0);
                            continue;
                        }
                        // SAFETY: `src` and `dst` hold 32 values each;
                        // unaligned loads and stores.
                        unsafe {
                            let v = _mm512_cvtne2ps_pbh(
                                _mm512_loadu_ps(src.as_ptr().add(16)),
                                _mm512_loadu_ps(src.as_ptr()),
                            );
                            let v = _mm512_maskz_mov_epi16(
                                mask,
                                std::mem::transmute::<__m512bh, __m512i>(v),
                            );
                            _mm512_storeu_si512(dst.as_mut_ptr().cast(), v);
                        }
                    }
                }
            }
        };
        let mut c = CBlock([0.0; 32 * 32]);
        // SAFETY: AMX is enabled (the caller's contract).
        let tiles = unsafe { TileState::new() };
        for rb in 0..blocks {
            for jb in (0..n).step_by(NR) {
                let jn = if jb + NR < n { jb + NR } else { 0 };
                for s0 in (0..steps).step_by(PASS_STEPS) {
                    // SAFETY: row block `rb < mp / 32`, steps `s0..s0 + ss <=
                    // kp / 32`: inside `a` (`mp * kp` values); the two panels
                    // `jb / 16`, `jb / 16 + 1` exist (`np` padded to 32) and
                    // hold `steps` KiB each; `c` holds 32 rows of 32 values.
                    // The prefetch addresses (the next strip's panels) are
                    // inside `panels` too, and prefetches never fault.
                    unsafe {
                        let bn = panels.as_ptr().add((jn / 16) * kp * 16 + s0 * 512);
                        let b0 = panels.as_ptr().add((jb / 16) * kp * 16);
                        block_tiled(
                            &tiles,
                            a.as_ptr().add((rb * steps + s0) * 1024).cast(),
                            b0.add(s0 * 512).cast(),
                            b0.add(kp * 16 + s0 * 512).cast(),
                            (steps - s0).min(PASS_STEPS),
                            c.0.as_mut_ptr(),
                            s0 > 0,
                            (bn.cast(), bn.add(kp * 16).cast()),
                        )
                    }
                }
                finish(rb, jb, &mut c.0);
            }
        }
        drop(tiles);
    }
}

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
pub(crate) use imp::{block_32x32, gemm_bf16, TileState};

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
    use super::Gemm;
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
            asm!(
                "tilezero tmm0",
                "tilezero tmm1",
                "tilezero tmm2",
                "tilezero tmm3",
                options(nostack, nomem)
            );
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
            let c1 = c.cast::<u8>().add(16 * c_stride).cast::<f32>();
            asm!(
                "tilestored [{c0} + {s} * 1], tmm0",
                "tilestored [{c1} + {s} * 1], tmm1",
                "tilestored [{c2} + {s} * 1], tmm2",
                "tilestored [{c3} + {s} * 1], tmm3",
                c0 = in(reg) c,
                c1 = in(reg) c.add(16),
                c2 = in(reg) c1,
                c3 = in(reg) c1.add(16),
                s = in(reg) c_stride,
                options(nostack)
            );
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
}

//! A packed, cache-blocked `f32` matrix product in safe SIMD (pulp), for 8-lane vectors
//! (AVX2 + FMA).
//!
//! The blocked layout of Goto and BLIS: the right operand is packed once per product into
//! panels of [`NR`] columns (per block of [`KC`] depth steps, `[depth][NR]` contiguous), the
//! left one per block of [`MC`] rows into panels of [`MR`] rows (`[depth][MR]`), and an
//! `MR × NR` register tile sums `a[i][k] · b[k][j]` over the depth: per step `MR` broadcasts
//! and two vector loads, all from L1, into twelve accumulators.
//!
//! Packing reads any strides (a transposed operand is transposed while it is packed, in
//! fixed-size blocks), so `A B`, `Aᵀ B`, `A Bᵀ` and `Aᵀ Bᵀ` run the same kernel on contiguous
//! panels. That is why it exists: faer reads an `Aᵀ B` product's right operand unpacked, one
//! depth step per row, and ran the weight gradients `dYᵀ X` at 60–75 % of its `A B` rate;
//! here they run as fast as the rest. The depth is summed in `KC` blocks in a fixed order and
//! the row tiles depend on the shape only, so a result depends on nothing but the operands.
//!
//! Elsewhere (other vector widths, `f64`) [`crate::gemm`] runs faer.

use pulp::{Simd, WithSimd};
use rayon::prelude::*;

use crate::scratch;

/// Rows of the register tile.
const MR: usize = 6;
/// Columns of the register tile: two 8-lane vectors.
const NR: usize = 16;
/// The vector width the kernel is written for.
const LANES: usize = 8;
/// Depth steps per packed block: an `NR`-column panel is `KC · NR · 4` = 16 KiB, so it and
/// an `MR`-row panel (6 KiB) stay in a 32 KiB L1.
const KC: usize = 256;
/// Rows per packed left block (`MC · KC · 4` = 96 KiB, in L2).
const MC: usize = 96;

/// A strided `f32` matrix over a slice: element `(i, j)` at `data[i · rs + j · cs]`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Strided<'a> {
    pub(crate) data: &'a [f32],
    pub(crate) rows: usize,
    pub(crate) cols: usize,
    pub(crate) rs: usize,
    pub(crate) cs: usize,
}

impl Strided<'_> {
    /// Rows `r0..r1` (a view).
    fn rows(self, r0: usize, r1: usize) -> Self {
        Self {
            data: &self.data[(r0 * self.rs).min(self.data.len())..],
            rows: r1 - r0,
            ..self
        }
    }
}

/// Whether this CPU runs the kernel (8-lane `f32` vectors with FMA).
pub(crate) fn available() -> bool {
    struct Lanes;
    impl WithSimd for Lanes {
        type Output = usize;
        #[inline(always)]
        fn with_simd<S: Simd>(self, _: S) -> usize {
            S::F32_LANES
        }
    }
    pulp::Arch::new().dispatch(Lanes) == LANES
}

/// `c (+)= a · b`, `c` row-major with rows `ldc` apart (long enough for its last row), on the
/// calling thread (`tile_rows: None`) or over the rayon pool in tiles of `tile_rows` rows of
/// `c`, one task each, after `b` is packed once (its panels in parallel). Returns `false`,
/// doing nothing, where [`available`] is false.
pub(crate) fn product(
    c: &mut [f32],
    ldc: usize,
    a: Strided<'_>,
    b: Strided<'_>,
    accumulate: bool,
    tile_rows: Option<usize>,
) -> bool {
    debug_assert_eq!(a.cols, b.rows);
    if !available() {
        return false;
    }
    let (m, k, n) = (a.rows, a.cols, b.cols);
    if m == 0 || n == 0 {
        return true;
    }
    if k == 0 {
        if !accumulate {
            for i in 0..m {
                c[i * ldc..][..n].fill(0.0);
            }
        }
        return true;
    }
    let panels = n.div_ceil(NR);
    // every value is written by the packing below
    let mut bpack = scratch::take::<f32>(k * panels * NR);
    for (bi, block) in bpack.chunks_mut(KC * panels * NR).enumerate() {
        let k0 = bi * KC;
        let kc = (k - k0).min(KC);
        let pack = |(p, panel): (usize, &mut [f32])| pack_b_panel(b, k0, kc, p, panel);
        if tile_rows.is_some() {
            block.par_chunks_mut(kc * NR).enumerate().for_each(pack);
        } else {
            block.chunks_mut(kc * NR).enumerate().for_each(pack);
        }
    }
    let arch = pulp::Arch::new();
    let run = |c: &mut [f32], a: Strided<'_>| {
        arch.dispatch(Tiles {
            c,
            ldc,
            a,
            n,
            k,
            bpack: &bpack,
            accumulate,
        });
    };
    let len = (m - 1) * ldc + n;
    match tile_rows {
        Some(t) => c[..len]
            .par_chunks_mut(t * ldc)
            .enumerate()
            .for_each(|(i, tile)| run(tile, a.rows(i * t, (i * t + t).min(m)))),
        None => run(&mut c[..len], a),
    }
    scratch::give(bpack);
    true
}

/// The kernel loops over the rows of `a` against the packed right operand.
struct Tiles<'a> {
    c: &'a mut [f32],
    ldc: usize,
    a: Strided<'a>,
    n: usize,
    k: usize,
    bpack: &'a [f32],
    accumulate: bool,
}

impl WithSimd for Tiles<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let Self {
            c,
            ldc,
            a,
            n,
            k,
            bpack,
            accumulate,
        } = self;
        if S::F32_LANES != LANES {
            // `available` ruled this out; never reached
            return;
        }
        let m = a.rows;
        let panels = n.div_ceil(NR);
        let mut apack = vec![0.0f32; MC.next_multiple_of(MR) * KC];
        let mut edge = [0.0f32; NR];
        for k0 in (0..k).step_by(KC) {
            let kc = (k - k0).min(KC);
            let bblock = &bpack[k0 * panels * NR..][..kc * panels * NR];
            let add = accumulate || k0 > 0;
            for i0 in (0..m).step_by(MC) {
                let i1 = (i0 + MC).min(m);
                pack_a(a, i0, i1, k0, kc, &mut apack);
                for p in 0..panels {
                    let j0 = p * NR;
                    let w = (n - j0).min(NR);
                    let (bv, _) = S::as_simd_f32s(&bblock[p * kc * NR..][..kc * NR]);
                    let a_panels = apack.chunks_exact(kc * MR).take((i1 - i0).div_ceil(MR));
                    for (ip, ap) in a_panels.enumerate() {
                        let r0 = i0 + ip * MR;
                        let acc = tile(simd, ap, bv);
                        for (i, acc) in acc.iter().enumerate().take((i1 - r0).min(MR)) {
                            let row = &mut c[(r0 + i) * ldc + j0..];
                            if w == NR {
                                let (cv, _) = S::as_mut_simd_f32s(&mut row[..NR]);
                                for (d, &s) in cv.iter_mut().zip(acc) {
                                    *d = if add { simd.add_f32s(*d, s) } else { s };
                                }
                            } else {
                                let (ev, _) = S::as_mut_simd_f32s(&mut edge);
                                ev.copy_from_slice(acc);
                                for (d, &s) in row[..w].iter_mut().zip(&edge) {
                                    *d = if add { *d + s } else { s };
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

/// One register tile: an `MR`-row panel of `a` (`[depth][MR]`) times an `NR`-column panel of
/// `b` (`[depth][2 vectors]`).
#[inline(always)]
fn tile<S: Simd>(simd: S, a: &[f32], b: &[S::f32s]) -> [[S::f32s; 2]; MR] {
    let mut acc = [[simd.splat_f32s(0.0); 2]; MR];
    for (ak, bk) in a.chunks_exact(MR).zip(b.chunks_exact(2)) {
        for (row, &ai) in acc.iter_mut().zip(ak) {
            let ai = simd.splat_f32s(ai);
            for (r, &bj) in row.iter_mut().zip(bk) {
                *r = simd.mul_add_e_f32s(ai, bj, *r);
            }
        }
    }
    acc
}

/// Panel `p` (columns `p · NR ..`) of the depth block `k0 .. k0 + kc` of `b`, laid out
/// `[depth][NR]`; columns past the last are zero.
fn pack_b_panel(b: Strided<'_>, k0: usize, kc: usize, p: usize, panel: &mut [f32]) {
    let j0 = p * NR;
    let w = (b.cols - j0).min(NR);
    if w == NR && b.cs == 1 {
        for (kk, dst) in panel.chunks_exact_mut(NR).enumerate() {
            let dst: &mut [f32; NR] = dst.try_into().expect("a panel row is NR long");
            *dst = b.data[(k0 + kk) * b.rs + j0..][..NR]
                .try_into()
                .expect("a slice of NR");
        }
        return;
    }
    if w == NR && b.rs == 1 {
        // `b` is a transposed row-major matrix: its columns are contiguous rows
        let cols: [&[f32]; NR] = core::array::from_fn(|j| &b.data[(j0 + j) * b.cs + k0..][..kc]);
        interleave(&cols, panel, kc);
        return;
    }
    panel.fill(0.0);
    for j in 0..w {
        let col = &b.data[(j0 + j) * b.cs + k0 * b.rs..];
        for (kk, dst) in panel.iter_mut().skip(j).step_by(NR).take(kc).enumerate() {
            *dst = col[kk * b.rs];
        }
    }
}

/// Rows `i0..i1` and the depth block `k0..k0 + kc` of `a` into `MR`-row panels laid out
/// `[depth][MR]`; rows past `i1` are zero.
fn pack_a(a: Strided<'_>, i0: usize, i1: usize, k0: usize, kc: usize, out: &mut [f32]) {
    let panels = out.chunks_exact_mut(kc * MR).take((i1 - i0).div_ceil(MR));
    for (p, panel) in panels.enumerate() {
        let r0 = i0 + p * MR;
        let h = (i1 - r0).min(MR);
        if h == MR && a.rs == 1 {
            // `a` is a transposed row-major matrix: a depth step's MR values are contiguous
            for (kk, dst) in panel.chunks_exact_mut(MR).enumerate() {
                let dst: &mut [f32; MR] = dst.try_into().expect("a panel row is MR long");
                *dst = a.data[(k0 + kk) * a.cs + r0..][..MR]
                    .try_into()
                    .expect("a slice of MR");
            }
            continue;
        }
        if h == MR && a.cs == 1 {
            let rows: [&[f32]; MR] = core::array::from_fn(|i| &a.data[(r0 + i) * a.rs + k0..][..kc]);
            interleave(&rows, panel, kc);
            continue;
        }
        panel.fill(0.0);
        for i in 0..h {
            let row = &a.data[(r0 + i) * a.rs + k0 * a.cs..];
            for (kk, dst) in panel.iter_mut().skip(i).step_by(MR).take(kc).enumerate() {
                *dst = row[kk * a.cs];
            }
        }
    }
}

/// `out[kk · R + i] = rows[i][kk]` for `kk < kc` (each row `kc` long): `R` rows interleaved
/// per depth step, in blocks of 8 steps of fixed size (no bounds checks inside a block).
fn interleave<const R: usize>(rows: &[&[f32]; R], out: &mut [f32], kc: usize) {
    const B: usize = 8;
    let full = kc / B * B;
    for (blk, dst) in out[..full * R].chunks_exact_mut(B * R).enumerate() {
        let src: [&[f32; B]; R] =
            core::array::from_fn(|i| rows[i][blk * B..][..B].try_into().expect("a block of 8"));
        for kk in 0..B {
            for (i, s) in src.iter().enumerate() {
                dst[kk * R + i] = s[kk];
            }
        }
    }
    for kk in full..kc {
        for (i, row) in rows.iter().enumerate() {
            out[kk * R + i] = row[kk];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{KC, MC, MR, NR, Strided, product};

    fn seeded(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5
            })
            .collect()
    }

    /// Every stride combination (each operand row-major, transposed, or with both strides
    /// above one), edge tiles in both directions, depths across several `KC` blocks, a
    /// destination with a wider row stride, replace and accumulate, one thread and tiles:
    /// against a naive product in f64.
    #[test]
    fn products_match_a_naive_product_for_every_layout_and_edge() {
        if !super::available() {
            return;
        }
        let shapes = [
            (1, 1, 1),
            (MR - 1, 3, NR + 1),
            (MC + MR + 1, 2 * KC + 7, 3 * NR - 5),
            (2 * MR, KC, NR),
        ];
        for (m, k, n) in shapes {
            // (rs, cs, storage length) per layout of an r × c matrix
            let layouts = |r: usize, c: usize| {
                [
                    (c, 1, r * c),
                    (1, r, r * c),
                    (2 * c + 1, 2, 2 * c * r + r + 2 * c),
                ]
            };
            for (ars, acs, alen) in layouts(m, k) {
                for (brs, bcs, blen) in layouts(k, n) {
                    let (ad, bd) = (seeded(alen, 1), seeded(blen, 2));
                    let a = Strided {
                        data: &ad,
                        rows: m,
                        cols: k,
                        rs: ars,
                        cs: acs,
                    };
                    let b = Strided {
                        data: &bd,
                        rows: k,
                        cols: n,
                        rs: brs,
                        cs: bcs,
                    };
                    let ldc = n + 3;
                    for (accumulate, tiles) in [(false, None), (true, Some(2 * MR + 1))] {
                        let init = seeded((m - 1) * ldc + n, 3);
                        let mut c = init.clone();
                        assert!(product(&mut c, ldc, a, b, accumulate, tiles));
                        for i in 0..m {
                            for j in 0..ldc.min(c.len() - i * ldc) {
                                let got = f64::from(c[i * ldc + j]);
                                let before = f64::from(init[i * ldc + j]);
                                if j >= n {
                                    assert_eq!(got, before, "a column past the product was written");
                                    continue;
                                }
                                let mut want: f64 = (0..k)
                                    .map(|p| {
                                        f64::from(ad[i * ars + p * acs]) * f64::from(bd[p * brs + j * bcs])
                                    })
                                    .sum();
                                if accumulate {
                                    want += before;
                                }
                                assert!(
                                    (got - want).abs() < 1e-3,
                                    "{m}×{k}×{n} a ({ars},{acs}) b ({brs},{bcs}) acc {accumulate}: \
                                     ({i},{j}) {got} vs {want}"
                                );
                            }
                        }
                    }
                }
            }
        }
    }
}

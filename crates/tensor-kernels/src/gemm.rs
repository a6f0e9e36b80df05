//! Matrix products written straight into caller-owned buffers.
//!
//! The custom ops (dense layers, attention, the convolution of [`crate::conv`]) use this instead of
//! candle's `matmul` inside their kernels: candle allocates and zeroes a new tensor per product
//! and spreads every product over the thread pool, which inside a per-image or per-sample
//! parallel task means nested scheduling, an extra copy of every result and an allocation per
//! block. Products here take views over plain slices with accumulation into an existing
//! buffer (`dW += colsᵀ · dY` with no temporary), strided operands and destinations (one
//! head's columns of a token-major tensor, read and written in place) and a caller-chosen
//! parallelism.
//!
//! A product on the pool is split here: the destination's rows are cut into tiles whose size
//! depends on the shape only, one task each; the inner dimension is never split, so a result
//! does not depend on the thread count. For `f32` on a CPU with 8-lane vectors (AVX2 + FMA),
//! a pooled product runs the crate's packed kernel (module `packed`: the right operand
//! packed once, then the tiles); in the attention block's training step that measured 2–5 %
//! faster than faer (paired steps, 2 threads), mostly from the weight gradients `dYᵀ X`,
//! which faer ran at 60–75 % of its `A B` rate. Otherwise — `f64`, other CPUs, and every
//! product on one thread (per image, per sample, per head) — faer runs it, and each tile is
//! one single-threaded faer product that then cleans its vector state (faer's AVX-512
//! kernels leave the upper register halves dirty).

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

/// The element types the products run on: candle's `f32`/`f64` that faer also knows.
pub trait Field: candle_core::WithDType + faer::traits::ComplexField {
    /// `dst (+)= lhs · rhs` by the crate's packed kernel ([`crate::packed`]) on the calling
    /// thread or in `tile_rows` tiles over the pool; `false` (nothing done) where it has none
    /// for this type and CPU.
    #[doc(hidden)]
    fn packed_product(
        dst: &mut [Self],
        dst_row_stride: usize,
        lhs: RowMajor<'_, Self>,
        rhs: RowMajor<'_, Self>,
        accumulate: bool,
        tile_rows: Option<usize>,
    ) -> bool;
}

impl Field for f32 {
    fn packed_product(
        dst: &mut [f32],
        dst_row_stride: usize,
        lhs: RowMajor<'_, f32>,
        rhs: RowMajor<'_, f32>,
        accumulate: bool,
        tile_rows: Option<usize>,
    ) -> bool {
        crate::packed::product(
            dst,
            dst_row_stride,
            lhs.strided(),
            rhs.strided(),
            accumulate,
            tile_rows,
        )
    }
}

impl Field for f64 {
    fn packed_product(
        _: &mut [f64],
        _: usize,
        _: RowMajor<'_, f64>,
        _: RowMajor<'_, f64>,
        _: bool,
        _: Option<usize>,
    ) -> bool {
        false
    }
}

/// A row-major `(rows, cols)` matrix over a slice (rows `row_stride` elements apart),
/// optionally read transposed.
#[derive(Debug, Clone, Copy)]
pub struct RowMajor<'a, T> {
    data: &'a [T],
    rows: usize,
    cols: usize,
    row_stride: usize,
    transposed: bool,
}

impl<'a, T> RowMajor<'a, T> {
    /// `data` as a row-major `(rows, cols)` matrix.
    ///
    /// # Panics
    /// When `data.len() != rows · cols` (a kernel bug, not an input error).
    #[must_use]
    pub fn new(data: &'a [T], rows: usize, cols: usize) -> Self {
        assert_eq!(
            data.len(),
            rows * cols,
            "row-major view: length does not match {rows}×{cols}"
        );
        Self {
            data,
            rows,
            cols,
            row_stride: cols,
            transposed: false,
        }
    }

    /// `data` as a row-major `(rows, cols)` matrix whose rows start `row_stride` elements
    /// apart (for example one head's columns of a `(tokens, heads·d)` matrix).
    ///
    /// # Panics
    /// When `data` is too short for the last row or `row_stride < cols` (a kernel bug).
    #[must_use]
    pub fn with_stride(data: &'a [T], rows: usize, cols: usize, row_stride: usize) -> Self {
        assert!(
            row_stride >= cols && (rows == 0 || data.len() >= (rows - 1) * row_stride + cols),
            "strided view: {} elements cannot hold {rows}×{cols} rows {row_stride} apart",
            data.len()
        );
        Self {
            data,
            rows,
            cols,
            row_stride,
            transposed: false,
        }
    }

    /// The transpose (a view, nothing is copied).
    #[must_use]
    pub fn t(self) -> Self {
        Self {
            transposed: !self.transposed,
            ..self
        }
    }

    /// Rows as read (after the transpose).
    #[must_use]
    pub fn nrows(&self) -> usize {
        if self.transposed { self.cols } else { self.rows }
    }

    /// Columns as read (after the transpose).
    #[must_use]
    pub fn ncols(&self) -> usize {
        if self.transposed { self.rows } else { self.cols }
    }

    /// Rows `r0..r1` as read (a view).
    fn rows(self, r0: usize, r1: usize) -> Self {
        debug_assert!(r0 <= r1 && r1 <= self.nrows());
        if self.transposed {
            // rows of the transpose are columns of the stored matrix
            Self {
                data: &self.data[r0.min(self.data.len())..],
                cols: r1 - r0,
                ..self
            }
        } else {
            Self {
                data: &self.data[(r0 * self.row_stride).min(self.data.len())..],
                rows: r1 - r0,
                ..self
            }
        }
    }

    fn view(&self) -> MatRef<'a, T> {
        let m = if self.rows == 0 {
            MatRef::from_row_major_slice(&self.data[..0], 0, self.cols)
        } else {
            let len = (self.rows - 1) * self.row_stride + self.cols;
            MatRef::from_row_major_slice_with_stride(&self.data[..len], self.rows, self.cols, self.row_stride)
        };
        if self.transposed { m.transpose() } else { m }
    }
}

impl<'a> RowMajor<'a, f32> {
    /// The matrix as read, with its element strides.
    fn strided(self) -> crate::packed::Strided<'a> {
        let (rs, cs) = if self.transposed {
            (1, self.row_stride)
        } else {
            (self.row_stride, 1)
        };
        crate::packed::Strided {
            data: self.data,
            rows: self.nrows(),
            cols: self.ncols(),
            rs,
            cs,
        }
    }
}

/// How a product runs: on the calling thread, or split over up to `n` rayon threads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Threads {
    /// The calling thread only (the caller is already one of several parallel tasks).
    One,
    /// Up to this many threads of the rayon pool.
    Pool(usize),
}

impl Threads {
    /// One thread when there are at least as many independent tasks as pool threads, else the
    /// pool.
    #[must_use]
    pub fn for_tasks(tasks: usize) -> Self {
        let n = rayon::current_num_threads();
        if tasks >= n || n <= 1 {
            Self::One
        } else {
            Self::Pool(n)
        }
    }

    /// How many threads the product may use.
    fn count(self) -> usize {
        match self {
            Self::One => 1,
            Self::Pool(n) => n.max(1),
        }
    }
}

/// Destination rows per tile of a pooled product: a function of the row count only (not of
/// the thread count), so results stay independent of the pool. Below 128 rows the product is
/// not tiled by rows (see [`matmul_into_strided`]).
fn row_tile(rows: usize) -> usize {
    let r = if rows < 1024 {
        rows.div_ceil(2)
    } else {
        rows.div_ceil(16).max(512)
    };
    r.next_multiple_of(16)
}

/// `dst = lhs · rhs` (or `dst += lhs · rhs` when `accumulate`), `dst` row-major
/// `(lhs.nrows(), rhs.ncols())`.
///
/// # Panics
/// On mismatched shapes (a kernel bug, not an input error).
pub fn matmul_into<T: Field>(
    dst: &mut [T],
    lhs: RowMajor<'_, T>,
    rhs: RowMajor<'_, T>,
    accumulate: bool,
    threads: Threads,
) {
    let (m, n) = (lhs.nrows(), rhs.ncols());
    assert_eq!(dst.len(), m * n, "matmul: destination is not {m}×{n}");
    matmul_into_strided(dst, n, lhs, rhs, accumulate, threads);
}

/// [`matmul_into`] with the destination's rows `dst_row_stride` elements apart (columns in
/// between are left alone).
///
/// # Panics
/// On mismatched shapes or a destination too short (a kernel bug, not an input error).
pub fn matmul_into_strided<T: Field>(
    dst: &mut [T],
    dst_row_stride: usize,
    lhs: RowMajor<'_, T>,
    rhs: RowMajor<'_, T>,
    accumulate: bool,
    threads: Threads,
) {
    let (m, n) = (lhs.nrows(), rhs.ncols());
    assert_eq!(lhs.ncols(), rhs.nrows(), "matmul: inner dimensions differ");
    if m == 0 || n == 0 {
        return;
    }
    assert!(
        dst_row_stride >= n && dst.len() >= (m - 1) * dst_row_stride + n,
        "matmul: destination of {} elements cannot hold {m}×{n} rows {dst_row_stride} apart",
        dst.len()
    );
    let len = (m - 1) * dst_row_stride + n;
    let dst = &mut dst[..len];
    let pool = threads.count();
    if pool <= 1 || m < 128 {
        // Few rows (a head layer's batch): faer's own split over output blocks; its pool
        // threads are cleaned afterwards.
        product(
            dst,
            dst_row_stride,
            lhs,
            rhs,
            accumulate,
            if pool <= 1 { Par::Seq } else { Par::rayon(pool) },
        );
        if pool > 1 {
            rayon::broadcast(|_| clear_upper_state());
        }
        return;
    }
    let tile = row_tile(m);
    if T::packed_product(dst, dst_row_stride, lhs, rhs, accumulate, Some(tile)) {
        return;
    }
    // faer (f64, or a CPU without 8-lane vectors)
    dst.par_chunks_mut(tile * dst_row_stride)
        .enumerate()
        .for_each(|(i, block)| {
            let r0 = i * tile;
            let r1 = (r0 + tile).min(m);
            product(block, dst_row_stride, lhs.rows(r0, r1), rhs, accumulate, Par::Seq);
        });
}

/// One faer product into `dst` (rows `dst_row_stride` apart, exactly long enough), then the
/// calling thread's vector state cleaned.
fn product<T: Field>(
    dst: &mut [T],
    dst_row_stride: usize,
    lhs: RowMajor<'_, T>,
    rhs: RowMajor<'_, T>,
    accumulate: bool,
    par: Par,
) {
    let (m, n) = (lhs.nrows(), rhs.ncols());
    // The transpose of a column-major view: faer 0.24.4's `from_row_major_slice_with_stride_mut`
    // builds a column-major layout (unit row stride) and so writes outside its slice.
    let out = MatMut::from_column_major_slice_with_stride_mut(dst, n, m, dst_row_stride).transpose_mut();
    let accum = if accumulate { Accum::Add } else { Accum::Replace };
    faer::linalg::matmul::matmul(
        out,
        accum,
        lhs.view(),
        rhs.view(),
        <T as candle_core::WithDType>::from_f64(1.0),
        par,
    );
    clear_upper_state();
}

/// Leaves the vector registers' upper halves clean after faer's AVX-512 kernels (which return
/// with them dirty): a function compiled with AVX that touches a wide register ends with
/// `vzeroupper`. Without it, the SSE code that follows on the same thread (libm's `expf` in a
/// softmax, plain loops) pays a state-transition penalty on every instruction.
fn clear_upper_state() {
    struct Touch;
    impl pulp::WithSimd for Touch {
        type Output = ();
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, simd: S) {
            let z = simd.splat_f32s(0.0);
            std::hint::black_box(simd.add_f32s(z, z));
        }
    }
    pulp::Arch::new().dispatch(Touch);
}

#[cfg(test)]
mod tests {
    use super::{RowMajor, Threads, matmul_into, matmul_into_strided};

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

    /// Every transpose combination, replace and accumulate, one thread and the pool, at sizes
    /// that take faer's small-matrix path and its blocked one, against a naive triple loop in
    /// f64; in `f32` (pooled products on the packed kernel where the CPU has it) and in `f64`
    /// (always faer, so its row tiles stay tested).
    #[test]
    fn products_match_a_naive_product_for_every_transpose_size_and_mode() {
        check_naive::<f32>(1e-3);
        check_naive::<f64>(1e-9);
    }

    fn check_naive<T: super::Field>(tolerance: f64) {
        let to = |v: Vec<f32>| -> Vec<T> { v.into_iter().map(|x| T::from_f64(f64::from(x))).collect() };
        for (m, k, n) in [
            (3, 5, 4),
            (64, 64, 64),
            (700, 256, 96),
            (300, 1024, 70),
            (160, 640, 200),
        ] {
            for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
                let a = to(seeded(m * k, 1));
                let b = to(seeded(k * n, 2));
                let at = |i: usize, p: usize| (if ta { a[p * m + i] } else { a[i * k + p] }).to_f64();
                let bt = |p: usize, j: usize| (if tb { b[j * k + p] } else { b[p * n + j] }).to_f64();
                let lhs = if ta {
                    RowMajor::new(&a, k, m).t()
                } else {
                    RowMajor::new(&a, m, k)
                };
                let rhs = if tb {
                    RowMajor::new(&b, n, k).t()
                } else {
                    RowMajor::new(&b, k, n)
                };
                for (accumulate, threads) in [(false, Threads::One), (true, Threads::Pool(2))] {
                    let init = to(seeded(m * n, 3));
                    let mut got = init.clone();
                    matmul_into(&mut got, lhs, rhs, accumulate, threads);
                    let mut worst = 0.0f64;
                    for i in 0..m {
                        for j in 0..n {
                            let mut want: f64 = (0..k).map(|p| at(i, p) * bt(p, j)).sum();
                            if accumulate {
                                want += init[i * n + j].to_f64();
                            }
                            worst = worst.max((got[i * n + j].to_f64() - want).abs());
                        }
                    }
                    assert!(
                        worst < tolerance,
                        "{} {m}×{k}×{n} ta {ta} tb {tb} accumulate {accumulate}: max error {worst}",
                        T::DTYPE.as_str()
                    );
                }
            }
        }
    }

    /// A pooled product is tiled by shape only: the same bits for any thread count.
    #[test]
    fn pooled_products_do_not_depend_on_the_thread_count() {
        let (m, k, n) = (1500, 64, 80);
        let a = seeded(m * k, 7);
        let b = seeded(n * k, 8);
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("a rayon pool");
            let mut c = vec![0.0f32; m * n];
            pool.install(|| {
                matmul_into(
                    &mut c,
                    RowMajor::new(&a, m, k),
                    RowMajor::new(&b, n, k).t(),
                    false,
                    Threads::Pool(threads),
                );
            });
            c
        };
        let two = run(2);
        for threads in [3, 4] {
            let other = run(threads);
            assert!(
                two.iter().zip(&other).all(|(x, y)| x.to_bits() == y.to_bits()),
                "{threads} threads differ from 2"
            );
        }
    }

    /// A deep `Aᵀ B` on the pool (a weight gradient's shape, tall and wide) reads strided
    /// operands and writes a strided destination like the plain product of copies.
    #[test]
    fn deep_transposed_products_read_and_write_column_blocks() {
        let (k, width) = (600, 600);
        let a = seeded(k * width, 9);
        let b = seeded(k * width, 10);
        for (m, n) in [(130, 550), (550, 130)] {
            let copy = |src: &[f32], cols: usize| -> Vec<f32> {
                (0..k)
                    .flat_map(|p| src[p * width + 7..][..cols].to_vec())
                    .collect()
            };
            let (ac, bc) = (copy(&a, m), copy(&b, n));
            let mut want = vec![0.0f32; m * n];
            matmul_into(
                &mut want,
                RowMajor::new(&ac, k, m).t(),
                RowMajor::new(&bc, k, n),
                false,
                Threads::One,
            );
            let mut dst = seeded(m * (n + 5), 11);
            let before = dst.clone();
            matmul_into_strided(
                &mut dst,
                n + 5,
                RowMajor::with_stride(&a[7..], k, m, width).t(),
                RowMajor::with_stride(&b[7..], k, n, width),
                true,
                Threads::Pool(2),
            );
            for i in 0..m {
                for j in 0..n + 5 {
                    let (got, old) = (dst[i * (n + 5) + j], before[i * (n + 5) + j]);
                    if j < n {
                        let w = old + want[i * n + j];
                        assert!((got - w).abs() < 1e-3, "{m}×{n} ({i}, {j}): {got} vs {w}");
                    } else {
                        assert_eq!(got.to_bits(), old.to_bits(), "{m}×{n} ({i}, {j}) touched");
                    }
                }
            }
        }
    }

    /// One head's columns of token-major matrices, read and written in place: the same as
    /// the product of the copied-out blocks, and the columns in between untouched.
    #[test]
    fn strided_views_and_destinations_address_one_column_block() {
        let (n, m, d, width) = (7, 5, 3, 12);
        let q = seeded(n * width, 4);
        let k = seeded(m * width, 5);
        let col = 6; // the third head of four
        let mut dst = seeded(n * 2 * width, 6);
        let before = dst.clone();
        let lhs = RowMajor::with_stride(&q[col..], n, d, width);
        let rhs = RowMajor::with_stride(&k[col..], m, d, width).t();
        matmul_into_strided(&mut dst[width + 1..], 2 * width, lhs, rhs, false, Threads::One);
        for i in 0..n {
            for j in 0..2 * width {
                let got = dst[i * 2 * width + j];
                if (width + 1..width + 1 + m).contains(&j) {
                    let jj = j - width - 1;
                    let want: f32 = (0..d)
                        .map(|p| q[i * width + col + p] * k[jj * width + col + p])
                        .sum();
                    assert!((got - want).abs() < 1e-5, "({i}, {jj}): {got} vs {want}");
                } else {
                    assert_eq!(
                        got.to_bits(),
                        before[i * 2 * width + j].to_bits(),
                        "({i}, {j}) touched"
                    );
                }
            }
        }
    }
}

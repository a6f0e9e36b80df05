//! Matrix products written straight into caller-owned buffers, through faer's matmul.
//!
//! The custom ops (dense layers, attention, `driving-net`'s convolution) use this instead of
//! candle's `matmul` inside their kernels: candle allocates and zeroes a new tensor per product
//! and spreads every product over the thread pool, which inside a per-image or per-sample
//! parallel task means nested scheduling, an extra copy of every result and an allocation per
//! block. faer's views over plain slices give AVX-512/AVX2 kernels (runtime-dispatched) with
//! accumulation into an existing buffer (`dW += colsᵀ · dY` with no temporary), strided
//! operands and destinations (one head's columns of a token-major tensor, read and written in
//! place) and a caller-chosen parallelism. faer splits a product over its output blocks, never
//! over the inner dimension, so a result does not depend on the thread count.

use faer::{Accum, MatMut, MatRef, Par};

/// The element types the products run on: candle's `f32`/`f64` that faer also knows.
pub trait Field: candle_core::WithDType + faer::traits::ComplexField {}

impl<T: candle_core::WithDType + faer::traits::ComplexField> Field for T {}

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

    fn par(self) -> Par {
        match self {
            Self::One | Self::Pool(0 | 1) => Par::Seq,
            Self::Pool(n) => Par::rayon(n),
        }
    }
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
    // The transpose of a column-major view: faer 0.24.4's `from_row_major_slice_with_stride_mut`
    // builds a column-major layout (unit row stride) and so writes outside its slice.
    let out = MatMut::from_column_major_slice_with_stride_mut(&mut dst[..len], n, m, dst_row_stride)
        .transpose_mut();
    let accum = if accumulate { Accum::Add } else { Accum::Replace };
    faer::linalg::matmul::matmul(
        out,
        accum,
        lhs.view(),
        rhs.view(),
        <T as candle_core::WithDType>::from_f64(1.0),
        threads.par(),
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
    /// that take faer's small-matrix path and its blocked one, against a naive triple loop in f64.
    #[test]
    fn products_match_a_naive_product_for_every_transpose_size_and_mode() {
        for (m, k, n) in [(3, 5, 4), (64, 64, 64), (700, 256, 96), (300, 1024, 70)] {
            for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
                let a = seeded(m * k, 1);
                let b = seeded(k * n, 2);
                let at = |i: usize, p: usize| f64::from(if ta { a[p * m + i] } else { a[i * k + p] });
                let bt = |p: usize, j: usize| f64::from(if tb { b[j * k + p] } else { b[p * n + j] });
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
                    let init = seeded(m * n, 3);
                    let mut got = init.clone();
                    matmul_into(&mut got, lhs, rhs, accumulate, threads);
                    let mut worst = 0.0f64;
                    for i in 0..m {
                        for j in 0..n {
                            let mut want: f64 = (0..k).map(|p| at(i, p) * bt(p, j)).sum();
                            if accumulate {
                                want += f64::from(init[i * n + j]);
                            }
                            worst = worst.max((f64::from(got[i * n + j]) - want).abs());
                        }
                    }
                    assert!(
                        worst < 1e-3,
                        "{m}×{k}×{n} ta {ta} tb {tb} accumulate {accumulate}: max error {worst}"
                    );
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

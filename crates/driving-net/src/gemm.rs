//! Matrix products written straight into caller-owned buffers, through faer's matmul.
//!
//! The convolution op uses this instead of candle's `matmul` inside its kernels: candle allocates a
//! new tensor per product and spreads every product over the thread pool, which inside a
//! per-image parallel task means nested scheduling, an extra copy of every result and an
//! allocation per block. faer's views over plain slices give the same AVX-512/AVX2 kernels
//! (runtime-dispatched) with accumulation into an existing buffer (`dW += colsᵀ · dY` with no
//! temporary) and a caller-chosen parallelism.

use faer::{Accum, MatMut, MatRef, Par};

/// The element types the products run on: candle's `f32`/`f64` that faer also knows.
pub(crate) trait Field: candle_core::WithDType + faer::traits::ComplexField {}

impl<T: candle_core::WithDType + faer::traits::ComplexField> Field for T {}

/// A row-major `(rows, cols)` matrix over a slice, optionally read transposed.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RowMajor<'a, T> {
    data: &'a [T],
    rows: usize,
    cols: usize,
    transposed: bool,
}

impl<'a, T> RowMajor<'a, T> {
    /// `data` as a row-major `(rows, cols)` matrix.
    ///
    /// # Panics
    /// When `data.len() != rows · cols` (a kernel bug, not an input error).
    #[must_use]
    pub(crate) fn new(data: &'a [T], rows: usize, cols: usize) -> Self {
        assert_eq!(
            data.len(),
            rows * cols,
            "row-major view: length does not match {rows}×{cols}"
        );
        Self {
            data,
            rows,
            cols,
            transposed: false,
        }
    }

    /// The transpose (a view, nothing is copied).
    #[must_use]
    pub(crate) fn t(self) -> Self {
        Self {
            transposed: !self.transposed,
            ..self
        }
    }

    /// Rows as read (after the transpose).
    #[must_use]
    pub(crate) fn nrows(&self) -> usize {
        if self.transposed { self.cols } else { self.rows }
    }

    /// Columns as read (after the transpose).
    #[must_use]
    pub(crate) fn ncols(&self) -> usize {
        if self.transposed { self.rows } else { self.cols }
    }

    fn view(&self) -> MatRef<'a, T> {
        let m = MatRef::from_row_major_slice(self.data, self.rows, self.cols);
        if self.transposed { m.transpose() } else { m }
    }
}

/// How a product runs: on the calling thread, or split over up to `n` rayon threads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Threads {
    /// The calling thread only (the caller is already one of several parallel tasks).
    One,
    /// Up to this many threads of the rayon pool.
    Pool(usize),
}

impl Threads {
    /// One thread when there are at least as many independent tasks as pool threads, else the
    /// pool.
    #[must_use]
    pub(crate) fn for_tasks(tasks: usize) -> Self {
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
pub(crate) fn matmul_into<T: Field>(
    dst: &mut [T],
    lhs: RowMajor<'_, T>,
    rhs: RowMajor<'_, T>,
    accumulate: bool,
    threads: Threads,
) {
    let (m, n) = (lhs.nrows(), rhs.ncols());
    assert_eq!(lhs.ncols(), rhs.nrows(), "matmul: inner dimensions differ");
    assert_eq!(dst.len(), m * n, "matmul: destination is not {m}×{n}");
    if m == 0 || n == 0 {
        return;
    }
    let out = MatMut::from_row_major_slice_mut(dst, m, n);
    let accum = if accumulate { Accum::Add } else { Accum::Replace };
    faer::linalg::matmul::matmul(
        out,
        accum,
        lhs.view(),
        rhs.view(),
        <T as candle_core::WithDType>::from_f64(1.0),
        threads.par(),
    );
}

#[cfg(test)]
mod tests {
    use super::{RowMajor, Threads, matmul_into};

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
}

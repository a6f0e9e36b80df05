//! Reuse of large buffers across training steps.
//!
//! A training step allocates the same large activation and gradient buffers every time (a
//! PilotNet step: ~100 MB in buffers of 1–25 MB). Fresh ones come from the allocator as new
//! pages that the kernel zeroes on first touch — measured 8 % of a PilotNet step in
//! `clear_page` alone — and a buffer freed on one thread is not reused by an allocation on
//! another. The kernels that own such buffers for the length of a step (a layer stack's kept
//! activations, gradients handed between layers, packed inputs) give them back here when done
//! and take them from here on the next step (the convolution stack of [`crate::conv`]: PilotNet's
//! forward 44–51 → 39–43 ms, medians of 20 steps in 3 interleaved runs). The transformer
//! blocks take their kept activations and backward temporaries from here too, and the dense
//! layers and attention kernels their outputs (with products that overwrite instead of
//! accumulating onto zeroed or bias-filled buffers): the self-attention block's training step
//! went from 114–129 to 104–117 ms (medians of 30 steps, 4 interleaved runs, 2 threads).
//!
//! [`take`] returns a buffer whose contents are **unspecified** (values of an earlier use), so
//! a caller must write every element before reading it; [`take_zeroed`] clears it first. Only
//! buffers of at least [`MIN_LEN`] elements are kept, at most [`MAX_BYTES`] in all (the oldest
//! go first), so the pool never holds more than a step's worth of memory.

use std::sync::Mutex;

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, WithDType};

/// Buffers shorter than this go straight back to the allocator.
pub const MIN_LEN: usize = 1 << 16;

/// At most this many bytes are kept.
pub const MAX_BYTES: usize = 512 << 20;

static POOL: Mutex<Vec<CpuStorage>> = Mutex::new(Vec::new());

fn bytes(s: &CpuStorage) -> usize {
    match s {
        CpuStorage::F32(v) => 4 * v.len(),
        CpuStorage::F64(v) => 8 * v.len(),
        _ => 0,
    }
}

/// A buffer of exactly `len` elements, reused when one is kept, else newly zeroed. Its
/// contents are unspecified: write every element before reading.
#[must_use]
pub fn take<T: WithDType>(len: usize) -> Vec<T> {
    if len >= MIN_LEN
        && let Ok(mut pool) = POOL.lock()
        && let Some(i) = pool
            .iter()
            .position(|s| s.dtype() == T::DTYPE && bytes(s) == len * T::DTYPE.size_in_bytes())
        && let Ok(v) = T::cpu_storage_data(pool.swap_remove(i))
    {
        return v;
    }
    vec![T::zero(); len]
}

/// [`take`], cleared to zero.
#[must_use]
pub fn take_zeroed<T: WithDType>(len: usize) -> Vec<T> {
    let mut v = take::<T>(len);
    v.fill(T::zero());
    v
}

/// Keeps `v` for a later [`take`] (when it is long enough and the pool has room).
pub fn give<T: WithDType>(v: Vec<T>) {
    if v.len() < MIN_LEN {
        return;
    }
    let storage = T::to_cpu_storage_owned(v);
    if let Ok(mut pool) = POOL.lock() {
        pool.push(storage);
        let mut total: usize = pool.iter().map(bytes).sum();
        while total > MAX_BYTES && !pool.is_empty() {
            total -= bytes(&pool.remove(0));
        }
    }
}

/// Gives back every `f32`/`f64` buffer of `s` (other dtypes are dropped).
pub fn give_storage(s: CpuStorage) {
    match s {
        CpuStorage::F32(v) => give(v),
        CpuStorage::F64(v) => give(v),
        _ => {}
    }
}

/// Overwrites every pooled buffer with NaN: a test that runs a kernel after this fails if the
/// kernel reads a taken buffer before writing it. (Public for the tests of the crates whose
/// modules run the kernels; harmless elsewhere, since a taken buffer's contents are unspecified.)
pub fn poison() {
    if let Ok(mut pool) = POOL.lock() {
        for s in pool.iter_mut() {
            match s {
                CpuStorage::F32(v) => v.fill(f32::NAN),
                CpuStorage::F64(v) => v.fill(f64::NAN),
                _ => {}
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{MIN_LEN, give, take, take_zeroed};

    /// A given buffer comes back for the same length and dtype only; zeroed on request; short
    /// buffers are not kept. (One test: the pool is process-wide.)
    #[test]
    fn buffers_come_back_by_length_and_dtype() {
        let n = MIN_LEN + 17;
        give(vec![3.0f32; n]);
        // another dtype or length gets a fresh, zeroed buffer
        assert!(take::<f64>(n).iter().all(|&v| v == 0.0));
        assert!(take::<f32>(n + 1).iter().all(|&v| v == 0.0));
        // the kept one, contents as left
        let v = take::<f32>(n);
        assert_eq!(v.len(), n);
        assert!(v.iter().all(|&x| x == 3.0));
        give(v);
        let z = take_zeroed::<f32>(n);
        assert!(z.iter().all(|&x| x == 0.0));
        // short buffers are not kept
        give(vec![5.0f32; 8]);
        assert!(take::<f32>(8).iter().all(|&x| x == 0.0));
    }
}

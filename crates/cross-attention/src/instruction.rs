//! Instructions as plain indices and their one-hot encoding.

use candle_core::{DType, Device, Tensor};

use crate::{Error, Result};

/// The number of CIL instructions (follow lane 0, left 1, right 2, straight 3 — the order of
/// `dataset::Instruction::index`).
pub const N_INSTRUCTIONS: usize = 4;

/// Checks that every index is below `n`.
///
/// # Errors
/// [`Error::InstructionOutOfRange`] for the first index that is not.
pub fn check(instructions: &[usize], n: usize) -> Result<()> {
    match instructions.iter().find(|&&i| i >= n) {
        Some(&index) => Err(Error::InstructionOutOfRange {
            index,
            n_instructions: n,
        }),
        None => Ok(()),
    }
}

/// The one-hot matrix `(batch, n)` of `instructions`.
///
/// # Errors
/// On an index not below `n`.
pub fn one_hot(instructions: &[usize], n: usize, dtype: DType, device: &Device) -> Result<Tensor> {
    check(instructions, n)?;
    let mut data = vec![0f32; instructions.len() * n];
    for (row, &i) in instructions.iter().enumerate() {
        data[row * n + i] = 1.0;
    }
    Ok(Tensor::from_vec(data, (instructions.len(), n), device)?.to_dtype(dtype)?)
}

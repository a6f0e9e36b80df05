//! CIL module selection: one head per instruction, the instruction picks the head.

use candle_core::{Device, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::linear::{Mlp, MlpConfig};
use crate::{ConfigReason, Error, Result, instruction};

/// The configuration of [`ModuleSelection`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SelectionConfig {
    /// Number of instructions = number of branches.
    pub n_instructions: usize,
    /// The MLP of every branch.
    pub branch: MlpConfig,
}

impl SelectionConfig {
    /// Four branches, each the paper's steering head `input → 256 → 128 → 64 → 1`.
    #[must_use]
    pub fn steering(input_dim: usize) -> Self {
        Self {
            n_instructions: instruction::N_INSTRUCTIONS,
            branch: MlpConfig::steering_head(input_dim),
        }
    }
}

/// CIL's branched heads (Codevilla et al. 2018, `F(o, c) = A_c(J(o))`): every sample goes
/// through the branch of its instruction only, so only that branch receives its gradient.
///
/// Names: `branches.<instruction index>.fc<i>`.
#[derive(Debug, Clone)]
pub struct ModuleSelection {
    branches: Vec<Mlp>,
    input_dim: usize,
}

impl ModuleSelection {
    /// Builds the branches under `vb`.
    ///
    /// # Errors
    /// With no branch, or when the variable store refuses a shape.
    pub fn new(config: &SelectionConfig, vb: VarBuilder) -> Result<Self> {
        if config.n_instructions == 0 {
            return Err(Error::config(
                "n_instructions",
                ConfigReason::TooSmall {
                    value: config.n_instructions,
                    min: 1,
                },
            ));
        }
        let vb = vb.pp("branches");
        let branches = (0..config.n_instructions)
            .map(|c| Mlp::new(&config.branch, vb.pp(c.to_string())))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            branches,
            input_dim: config.branch.input_dim,
        })
    }

    /// `features`: `(batch, input_dim)`, `instructions`: one index per sample →
    /// `(batch, output_dim)`, row `i` computed by branch `instructions[i]`.
    ///
    /// # Errors
    /// On a wrong shape, a batch/instruction count mismatch or an index out of range.
    pub fn forward(&self, features: &Tensor, instructions: &[usize]) -> Result<Tensor> {
        let (b, f) = features.dims2()?;
        if f != self.input_dim || b != instructions.len() {
            return Err(Error::Shape {
                what: "module selection features",
                expected: format!("({}, {})", instructions.len(), self.input_dim),
                got: features.dims().to_vec(),
            });
        }
        instruction::check(instructions, self.branches.len())?;
        if let Some(&first) = instructions.first()
            && instructions.iter().all(|&c| c == first)
        {
            return self.branches[first].forward(features);
        }
        let device = features.device();
        let mut outputs = Vec::new();
        // position of sample i in the concatenation of the per-branch outputs
        let mut position = vec![0u32; b];
        let mut next = 0u32;
        for (c, branch) in self.branches.iter().enumerate() {
            #[expect(
                clippy::cast_possible_truncation,
                reason = "a sample index of the batch: far fewer than 2^32 samples"
            )]
            let rows: Vec<u32> = (0..b)
                .filter(|&i| instructions[i] == c)
                .map(|i| i as u32)
                .collect();
            if rows.is_empty() {
                continue;
            }
            for &i in &rows {
                position[i as usize] = next;
                next += 1;
            }
            let ids = index_tensor(rows, device)?;
            outputs.push(branch.forward(&features.index_select(&ids, 0)?)?);
        }
        let grouped = Tensor::cat(&outputs, 0)?;
        Ok(grouped.index_select(&index_tensor(position, device)?, 0)?)
    }
}

fn index_tensor(ids: Vec<u32>, device: &Device) -> Result<Tensor> {
    let n = ids.len();
    Ok(Tensor::from_vec(ids, n, device)?)
}

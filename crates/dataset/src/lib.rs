//! The types every dataset adapter emits: [`LidarScan`] (consumed by LiDAR odometry), the
//! common driving [`Frame`] (camera, LiDAR, measured steering, instruction, ground truth), the
//! high-level [`Instruction`], the [`DrivingDataset`] trait, the scene lookup the adapters share
//! ([`SceneTable`], with [`IndexError`] for an index past the end) and the naming rule of
//! folders of numbered files ([`numbered_files`]).
//!
//! What it does: [`LidarScan`] holds one sweep's points in the **sensor frame** (metres, `f32`),
//! the optional per-point columns (intensity, ring, time offset) and the axis convention of the
//! sensor frame, and checks on construction that every column has one value per point and that
//! every coordinate and float value is finite.
//!
//! What it does not do: no file or network IO, no format parsing, no frame conversion, no
//! de-skewing or filtering. Every function takes and returns values.

mod frame;
mod instruction;
mod numbered;
mod scan;
mod scene_table;

pub use frame::{BoxError, CameraImage, DrivingDataset, Frame, Instruction, SceneInfo};
pub use instruction::{FutureInstruction, InstructionError, InstructionRule};
pub use numbered::{NumberedFileError, numbered_files};
pub use scan::{Column, LidarScan, ScanError};
pub use scene_table::{IndexError, SceneTable};

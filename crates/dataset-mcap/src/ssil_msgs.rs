//! The project's own message types: `ssil_msgs/msg/Steering` (measured steering and the
//! expert's labels) and `ssil_msgs/msg/Instruction` (the high-level route command).
//!
//! On the wire the angles follow ROS (REP-103): **positive = left** (counter-clockwise about
//! `base_link` z), like `ackermann_msgs`. The project's [`dataset::Frame`] is positive = right;
//! the writer and reader flip the sign (an exact negation).

use dataset::Instruction;

use crate::cdr::{CdrReader, CdrWriter, RosMessage};
use crate::error::CdrError;
use crate::header::Header;

/// `ssil_msgs/msg/Steering`. A value that was not measured is NaN (ROS's convention for an
/// unknown float, as in `sensor_msgs/NavSatFix`); the reader maps NaN to `None`.
#[derive(Debug, Clone, PartialEq)]
pub struct Steering {
    /// The time the angles hold for.
    pub header: Header,
    /// Steering-wheel angle, radians, positive = left.
    pub steering_wheel_angle_rad: f64,
    /// Front-wheel (road-wheel) angle, radians, positive = left.
    pub wheel_angle_rad: f64,
}

impl RosMessage for Steering {
    const TYPE_NAME: &'static str = "ssil_msgs/msg/Steering";

    fn encode(&self, w: &mut CdrWriter) {
        self.header.encode(w);
        w.f64(self.steering_wheel_angle_rad);
        w.f64(self.wheel_angle_rad);
    }

    fn decode(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::decode(r)?,
            steering_wheel_angle_rad: r.f64("steering_wheel_angle_rad")?,
            wheel_angle_rad: r.f64("wheel_angle_rad")?,
        })
    }
}

/// The expert's label for one frame, in the project's sign convention (**positive = right**).
///
/// Recorded as an `ssil_msgs/msg/Steering` on the expert topic (negated there, see the module
/// documentation). Only valid labels are recorded; a frame without one has no message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpertLabel {
    /// Steering-wheel angle, radians, positive = right.
    pub steering_wheel_angle_rad: f64,
    /// Front-wheel angle, radians, positive = right.
    pub wheel_angle_rad: f64,
}

/// `ssil_msgs/msg/Instruction`: `uint8 command`, with CIL's numbering as constants.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InstructionMsg {
    /// The time the instruction is issued.
    pub header: Header,
    /// One of the `InstructionMsg::*` constants.
    pub command: u8,
}

impl InstructionMsg {
    /// Follow the lane (CIL 2).
    pub const FOLLOW_LANE: u8 = 2;
    /// Turn left at the next intersection (CIL 3).
    pub const LEFT: u8 = 3;
    /// Turn right at the next intersection (CIL 4).
    pub const RIGHT: u8 = 4;
    /// Go straight through the next intersection (CIL 5).
    pub const STRAIGHT: u8 = 5;

    /// The command code of an instruction.
    #[must_use]
    pub fn command_of(instruction: Instruction) -> u8 {
        match instruction {
            Instruction::FollowLane => Self::FOLLOW_LANE,
            Instruction::Left => Self::LEFT,
            Instruction::Right => Self::RIGHT,
            Instruction::Straight => Self::STRAIGHT,
        }
    }

    /// The instruction of the command code.
    ///
    /// # Errors
    /// [`CdrError::InvalidValue`] for a code other than 2..=5.
    pub fn instruction(&self) -> Result<Instruction, CdrError> {
        match self.command {
            Self::FOLLOW_LANE => Ok(Instruction::FollowLane),
            Self::LEFT => Ok(Instruction::Left),
            Self::RIGHT => Ok(Instruction::Right),
            Self::STRAIGHT => Ok(Instruction::Straight),
            other => Err(CdrError::InvalidValue {
                field: "command",
                reason: format!("unknown instruction command {other} (expected 2..=5)"),
            }),
        }
    }
}

impl RosMessage for InstructionMsg {
    const TYPE_NAME: &'static str = "ssil_msgs/msg/Instruction";

    fn encode(&self, w: &mut CdrWriter) {
        self.header.encode(w);
        w.u8(self.command);
    }

    fn decode(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::decode(r)?,
            command: r.u8("command")?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn instruction_codes_round_trip() {
        for ins in Instruction::ALL {
            let msg = InstructionMsg {
                header: Header::default(),
                command: InstructionMsg::command_of(ins),
            };
            assert_eq!(msg.instruction(), Ok(ins));
        }
        let bad = InstructionMsg {
            header: Header::default(),
            command: 9,
        };
        assert!(bad.instruction().is_err());
    }
}

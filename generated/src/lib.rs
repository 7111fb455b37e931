//! Emitted code for the shipped models, committed for reading and review.
//!
//! Each module is one file written by `gnms_codegen::shipped::builders` (the root `build.rs` writes the
//! same files into `OUT_DIR`, and the root test `generated_fresh` fails when this copy is stale). Do not
//! edit the model files; refresh them with `cargo run -p gnms-codegen --release -- generated/src`.

/// The paper's one-dimensional system x' = (1 + x) x + u.
pub mod scalar;

/// A cart-pole (4 states: position, angle, their rates; 1 control: force on the cart).
pub mod cartpole;

/// The cart-pole emitted in pieces of 16 statements (tests compare it with [`cartpole`]).
pub mod cartpole_split;

/// HyQ as in the paper: floating trunk, 12 joints, soft foot contacts (36 states in the Control
/// Toolbox layout, 12 joint torques), from `models/hyq.toml` with snapped quarter-turn rotations.
pub mod hyq;

/// A 6-DoF fixed-base arm (`models/arm6.toml`; 12 states, 6 torques).
pub mod arm6;

/// A double pendulum with both joints driven (`models/double_pendulum.toml`; 4 states, 2 torques).
pub mod double_pendulum;

//! gnms: Gauss-Newton shooting methods for robot optimal control.
//!
//! The facade over the solver family ([`solver`]), the code generator ([`codegen`]) and the emitted
//! models ([`generated`]).

pub mod handwritten;
pub mod paper;

pub use gnms_codegen as codegen;
pub use gnms_generated as generated;
pub use gnms_solver as solver;

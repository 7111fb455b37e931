//! Emitted code for the shipped models (committed for reading; refreshed by the code generator).

//! Symbolic engine (in progress).

//! Proc macro (in progress).

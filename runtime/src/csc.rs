//! A compressed-sparse-column matrix with the fields of `clarabel::algebra::CscMatrix`, for
//! builds without the `clarabel` feature (the active-set path reads the sparse QP's `P` and
//! `A` in this form).

use alloc::vec::Vec;

/// A matrix with `n` columns in CSC form: column `c` holds rows `rowval[colptr[c]..colptr[c + 1]]`
/// with values `nzval[..]` at the same positions.
#[derive(Clone, Debug)]
pub(crate) struct CscMatrix<T> {
    /// Columns.
    pub n: usize,
    /// Column starts into `rowval` / `nzval` (`n + 1` entries).
    pub colptr: Vec<usize>,
    /// Row of each stored entry.
    pub rowval: Vec<usize>,
    /// Value of each stored entry.
    pub nzval: Vec<T>,
}

impl<T> CscMatrix<T> {
    /// The matrix from its parts (as `clarabel::algebra::CscMatrix::new`; the row count is
    /// not stored).
    pub fn new(_m: usize, n: usize, colptr: Vec<usize>, rowval: Vec<usize>, nzval: Vec<T>) -> Self {
        CscMatrix {
            n,
            colptr,
            rowval,
            nzval,
        }
    }
}

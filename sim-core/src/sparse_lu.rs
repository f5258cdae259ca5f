//! A sparse LU solver with a fixed pattern: symbolic analysis once, numeric factorization many
//! times, solves in place. A thin wrapper over faer's low-level sparse LU so that the power flow
//! and the dynamic simulator reuse one ordering and one set of buffers.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::lu::partial_pivoting::factor::PartialPivLuParams;
use faer::sparse::linalg::lu::{factorize_symbolic_lu, LuRef, NumericLu, SymbolicLu};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::traits::ComplexField;
use faer::{Conj, MatMut, Par, Spec};

/// Failure of the linear solver.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum LinearSolveError {
    /// The matrix is singular (no pivot in column `column` of the permuted matrix).
    #[error("singular matrix (no pivot at step {step})")]
    Singular {
        /// Elimination step.
        step: usize,
    },
    /// faer reported an allocation or structural problem.
    #[error("sparse LU failed: {0}")]
    Other(String),
}

/// Sparse LU with a reusable symbolic factorization.
pub struct SparseLu<T: ComplexField> {
    n: usize,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    symbolic: SymbolicLu<usize>,
    numeric: NumericLu<usize, T>,
    factor_mem: MemBuffer,
    solve_mem: MemBuffer,
    factored: bool,
    n_factorizations: usize,
}

impl<T: ComplexField> std::fmt::Debug for SparseLu<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SparseLu")
            .field("n", &self.n)
            .field("nnz", &self.row_idx.len())
            .field("n_factorizations", &self.n_factorizations)
            .finish()
    }
}

impl<T: ComplexField> SparseLu<T> {
    /// Analyzes the pattern of an `n x n` CSC matrix (sorted row indices per column).
    pub fn new(n: usize, col_ptr: &[usize], row_idx: &[usize]) -> Result<Self, LinearSolveError> {
        let sym = SymbolicSparseColMatRef::new_checked(n, n, col_ptr, None, row_idx);
        let symbolic = factorize_symbolic_lu(sym, Default::default())
            .map_err(|e| LinearSolveError::Other(format!("{e:?}")))?;
        let params: Spec<PartialPivLuParams, T> = Default::default();
        let factor_req = symbolic.factorize_numeric_lu_scratch::<T>(Par::Seq, params);
        let solve_req = symbolic.solve_in_place_scratch::<T>(1, Par::Seq);
        Ok(SparseLu {
            n,
            col_ptr: col_ptr.to_vec(),
            row_idx: row_idx.to_vec(),
            symbolic,
            numeric: NumericLu::new(),
            factor_mem: MemBuffer::new(factor_req),
            solve_mem: MemBuffer::new(solve_req),
            factored: false,
            n_factorizations: 0,
        })
    }

    /// Dimension.
    pub fn n(&self) -> usize {
        self.n
    }

    /// How many numeric factorizations have been done.
    pub fn n_factorizations(&self) -> usize {
        self.n_factorizations
    }

    /// Numeric factorization of the matrix with the analyzed pattern and these values.
    pub fn factor(&mut self, values: &[T]) -> Result<(), LinearSolveError> {
        assert_eq!(
            values.len(),
            self.row_idx.len(),
            "values must match the analyzed pattern"
        );
        let sym = SymbolicSparseColMatRef::new_checked(
            self.n,
            self.n,
            &self.col_ptr,
            None,
            &self.row_idx,
        );
        let a = SparseColMatRef::new(sym, values);
        self.factored = false;
        self.symbolic
            .factorize_numeric_lu(
                &mut self.numeric,
                a,
                Par::Seq,
                MemStack::new(&mut self.factor_mem),
                Default::default(),
            )
            .map_err(|e| match e {
                faer::sparse::linalg::LuError::SymbolicSingular { index } => {
                    LinearSolveError::Singular { step: index }
                }
                other => LinearSolveError::Other(format!("{other:?}")),
            })?;
        self.factored = true;
        self.n_factorizations += 1;
        Ok(())
    }

    /// Solves `A x = rhs` in place with the last factorization.
    ///
    /// # Panics
    /// If no factorization succeeded yet, or `rhs.len() != n`.
    #[track_caller]
    pub fn solve_in_place(&mut self, rhs: &mut [T]) {
        assert!(self.factored, "solve before a successful factorization");
        assert_eq!(rhs.len(), self.n);
        let lu = LuRef::new_unchecked(&self.symbolic, &self.numeric);
        let n = self.n;
        let m = MatMut::from_column_major_slice_mut(rhs, n, 1);
        lu.solve_in_place_with_conj(Conj::No, m, Par::Seq, MemStack::new(&mut self.solve_mem));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_and_refactors() {
        // A = [[4, 1, 0], [1, 3, 0], [0, 2, 5]] in CSC.
        let col_ptr = [0, 2, 5, 6];
        let row_idx = [0, 1, 0, 1, 2, 2];
        let mut values = vec![4.0, 1.0, 1.0, 3.0, 2.0, 5.0];
        let mut lu = SparseLu::<f64>::new(3, &col_ptr, &row_idx).unwrap();
        lu.factor(&values).unwrap();
        // x = [1, 2, 3] -> b = A x
        let mut b = [4.0 + 2.0, 1.0 + 6.0, 4.0 + 15.0];
        lu.solve_in_place(&mut b);
        for (x, e) in b.iter().zip([1.0, 2.0, 3.0]) {
            assert!((x - e).abs() < 1e-12, "{b:?}");
        }
        // Same pattern, new values.
        values[5] = 10.0;
        lu.factor(&values).unwrap();
        let mut b = [6.0, 7.0, 4.0 + 30.0];
        lu.solve_in_place(&mut b);
        assert!((b[2] - 3.0).abs() < 1e-12);
        assert_eq!(lu.n_factorizations(), 2);
    }

    #[test]
    fn singular_is_an_error() {
        let col_ptr = [0, 1, 2];
        let row_idx = [0, 0];
        let mut lu = SparseLu::<f64>::new(2, &col_ptr, &row_idx).unwrap();
        assert!(lu.factor(&[1.0, 1.0]).is_err());
    }
}

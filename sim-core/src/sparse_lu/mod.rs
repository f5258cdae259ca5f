//! A sparse LU solver with a fixed pattern: ordering once, numeric factorization many times,
//! solves in place. It wraps faer's simplicial sparse LU (partial pivoting, Gilbert-Peierls)
//! and gives it an approximate-minimum-degree column order computed once on the pattern of
//! `A + A^T`.
//!
//! Refactorization: once faer has chosen the pivots, later factorizations of a matrix with the
//! same pattern reuse faer's L/U pattern and row order and only recompute values (what KLU calls
//! `klu_refactor`). A pivot that becomes small relative to its column (below
//! [`PIVOT_TOLERANCE`] times the largest candidate) sends that factorization back to faer for
//! fresh pivoting, so the fast path never trades accuracy for speed. On the 300-bus power-flow
//! Jacobian the refactorization takes about a tenth of faer's pivoting factorization.
//!
//! Why AMD and not faer's default COLAMD: power-network matrices are structurally symmetric
//! and, with their diagonal blocks, pivot on the diagonal in practice. COLAMD orders for the
//! worst row pivoting (the pattern of `A^T A`) and gives much more fill here; on the 300-bus
//! power-flow Jacobian AMD makes one factorization plus solve about 5 times faster (see
//! `benches/power_flow.rs`, group `jacobian_lu`). The same reasoning is why KLU uses AMD by
//! default.
//!
//! `kernels` has the update-list kernels (all of the solver's `unsafe`, bit-tested), `factors`
//! the factors with their level schedules and the refactorization, `partial` the partial
//! solves.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::perm::PermRef;
use faer::sparse::linalg::amd;
use faer::sparse::linalg::lu::simplicial::{
    factorize_simplicial_numeric_lu, factorize_simplicial_numeric_lu_scratch, SimplicialLu,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};

mod factors;
mod kernels;
mod partial;

pub use kernels::{LuScalar, Update};
pub use partial::PartialSolve;

use factors::Factors;
use partial::Partial;

/// A refactorized pivot below this fraction of the largest entry of its column triggers a fresh
/// pivoting factorization.
pub const PIVOT_TOLERANCE: f64 = 1e-3;

/// Failure of the linear solver.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum LinearSolveError {
    /// The matrix is singular (no pivot at elimination step `step`).
    #[error("singular matrix (no pivot at step {step})")]
    Singular {
        /// Elimination step.
        step: usize,
    },
    /// faer reported an allocation or structural problem.
    #[error("sparse LU failed: {0}")]
    Other(String),
}

/// Sparse LU with a reusable ordering and reusable buffers.
pub struct SparseLu<T: LuScalar> {
    n: usize,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    col_perm: Vec<usize>,
    col_perm_inv: Vec<usize>,
    row_perm: Vec<usize>,
    row_perm_inv: Vec<usize>,
    lu: SimplicialLu<usize, T>,
    factor_mem: MemBuffer,
    factored: bool,
    n_factorizations: usize,
    n_pivoting: usize,
    /// Our copy of the factors (valid when `factored`).
    factors: Factors<T>,
    /// Dense work vector, all zero between uses.
    work: Vec<T>,
    /// The solves' vector (overwritten by every solve; after a partial solve it holds what
    /// completing it needs).
    solve_work: Vec<T>,
    partial: Partial<T>,
    /// For each pivot column, the positions in `values` of its entries and their pivot rows.
    a_rows: Vec<usize>,
    /// Bumped by every factorization and every new partial pattern: a [`PartialSolve`] is
    /// completable only under the epoch that filled it.
    epoch: u64,
}

impl<T: LuScalar> std::fmt::Debug for SparseLu<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SparseLu")
            .field("n", &self.n)
            .field("nnz", &self.row_idx.len())
            .field("n_factorizations", &self.n_factorizations)
            .field("n_pivoting", &self.n_pivoting)
            .finish()
    }
}

impl<T: LuScalar> SparseLu<T> {
    /// Orders the pattern of an `n x n` CSC matrix (sorted row indices per column).
    pub fn new(n: usize, col_ptr: &[usize], row_idx: &[usize]) -> Result<Self, LinearSolveError> {
        let sym = SymbolicSparseColMatRef::new_checked(n, n, col_ptr, None, row_idx);
        let mut col_perm = vec![0usize; n];
        let mut col_perm_inv = vec![0usize; n];
        {
            let req = amd::order_maybe_unsorted_scratch::<usize>(n, row_idx.len());
            let mut mem = MemBuffer::new(req);
            amd::order_maybe_unsorted(
                &mut col_perm,
                &mut col_perm_inv,
                sym,
                amd::Control::default(),
                MemStack::new(&mut mem),
            )
            .map_err(|e| LinearSolveError::Other(format!("{e:?}")))?;
        }
        let factor_req: StackReq = factorize_simplicial_numeric_lu_scratch::<usize, T>(n, n);
        Ok(SparseLu {
            n,
            col_ptr: col_ptr.to_vec(),
            row_idx: row_idx.to_vec(),
            col_perm,
            col_perm_inv,
            row_perm: vec![0; n],
            row_perm_inv: vec![0; n],
            lu: SimplicialLu::new(),
            factor_mem: MemBuffer::new(factor_req),
            factored: false,
            n_factorizations: 0,
            n_pivoting: 0,
            factors: Factors::new(),
            work: vec![T::ZERO; n],
            solve_work: vec![T::ZERO; n],
            epoch: 0,
            partial: Partial::new(n),
            a_rows: vec![0; row_idx.len()],
        })
    }

    /// Dimension.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Stored entries of the L and U factors of the last factorization (fill diagnostics).
    pub fn factor_nnz(&self) -> (usize, usize) {
        if !self.factored {
            return (0, 0);
        }
        (
            self.lu.l_factor_unsorted().compute_nnz(),
            self.lu.u_factor_unsorted().compute_nnz(),
        )
    }

    /// How many numeric factorizations have been done.
    pub fn n_factorizations(&self) -> usize {
        self.n_factorizations
    }

    /// How many factorizations went through faer's pivoting path (the first one, and any whose
    /// pivots became too small).
    pub fn n_pivoting_factorizations(&self) -> usize {
        self.n_pivoting
    }

    /// Numeric factorization of the matrix with the analyzed pattern and these values: the
    /// refactorization fast path when pivots from an earlier factorization are available and
    /// still good, faer's pivoting factorization otherwise.
    pub fn factor(&mut self, values: &[T]) -> Result<(), LinearSolveError> {
        assert_eq!(
            values.len(),
            self.row_idx.len(),
            "values must match the analyzed pattern"
        );
        self.epoch += 1;
        if self.factored && self.refactor(values) {
            self.n_factorizations += 1;
            return Ok(());
        }
        self.factor_with_pivoting(values)
    }

    /// Numeric factorization that always chooses fresh pivots (faer's path).
    pub fn factor_with_pivoting(&mut self, values: &[T]) -> Result<(), LinearSolveError> {
        let sym = SymbolicSparseColMatRef::new_checked(
            self.n,
            self.n,
            &self.col_ptr,
            None,
            &self.row_idx,
        );
        let a = SparseColMatRef::new(sym, values);
        self.factored = false;
        self.epoch += 1;
        let col_perm = PermRef::new_checked(&self.col_perm, &self.col_perm_inv, self.n);
        factorize_simplicial_numeric_lu(
            &mut self.row_perm,
            &mut self.row_perm_inv,
            &mut self.lu,
            a,
            col_perm,
            MemStack::new(&mut self.factor_mem),
        )
        .map_err(|e| match e {
            faer::sparse::linalg::LuError::SymbolicSingular { index } => {
                LinearSolveError::Singular { step: index }
            }
            other => LinearSolveError::Other(format!("{other:?}")),
        })?;
        self.extract_factors();
        self.factored = true;
        self.n_factorizations += 1;
        self.n_pivoting += 1;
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
        let f = &self.factors;
        let z = &mut self.solve_work;
        // P A Q = L U: z = P b, L U z' = z, x = Q z'.
        for (zj, &r) in z.iter_mut().zip(&self.row_perm) {
            *zj = rhs[r];
        }
        // SAFETY: every target and source in the update lists is below `n` (they come from
        // faer's factors of an n x n matrix, see `extract_factors`) and `z.len() == n`. This
        // loop is the simulator's hot path, where the bounds checks cost about a third of the
        // time.
        #[allow(unsafe_code)]
        unsafe {
            T::apply_updates(z, &f.forward);
            T::apply_updates(z, &f.backward);
        }
        for ((zj, &c), &d) in z.iter().zip(&self.col_perm).zip(&f.diag_inv) {
            rhs[c] = *zj * d;
        }
    }

    /// Solves with faer's own triangular solves (kept to cross-check the fast path in tests).
    #[cfg(test)]
    fn solve_with_faer(&mut self, rhs: &mut [T]) {
        use faer::sparse::linalg::lu::simplicial::solve_in_place_scratch;
        use faer::{Conj, MatMut};
        let n = self.n;
        let mut mem = MemBuffer::new(solve_in_place_scratch::<usize, T>(n, 1, faer::Par::Seq));
        let row_perm = PermRef::new_checked(&self.row_perm, &self.row_perm_inv, n);
        let col_perm = PermRef::new_checked(&self.col_perm, &self.col_perm_inv, n);
        let m = MatMut::from_column_major_slice_mut(rhs, n, 1);
        self.lu.solve_in_place_with_conj(
            row_perm,
            col_perm,
            Conj::No,
            m,
            faer::Par::Seq,
            MemStack::new(&mut mem),
        );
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
        let mut b = [6.0, 7.0, 19.0];
        lu.solve_in_place(&mut b);
        for (x, e) in b.iter().zip([1.0, 2.0, 3.0]) {
            assert!((x - e).abs() < 1e-12, "{b:?}");
        }
        // Same pattern, new values.
        values[5] = 10.0;
        lu.factor(&values).unwrap();
        let mut b = [6.0, 7.0, 34.0];
        lu.solve_in_place(&mut b);
        assert!((b[2] - 3.0).abs() < 1e-12);
        assert_eq!(lu.n_factorizations(), 2);
    }

    #[test]
    fn needs_row_pivoting() {
        // [[0, 1], [1, 0]]: the diagonal is zero, partial pivoting must swap rows.
        let col_ptr = [0, 2, 4];
        let row_idx = [0, 1, 0, 1];
        let mut lu = SparseLu::<f64>::new(2, &col_ptr, &row_idx).unwrap();
        lu.factor(&[0.0, 1.0, 1.0, 0.0]).unwrap();
        let mut b = [2.0, 3.0];
        lu.solve_in_place(&mut b);
        assert_eq!(b, [3.0, 2.0]);
    }

    #[test]
    fn singular_is_an_error() {
        let col_ptr = [0, 1, 2];
        let row_idx = [0, 0];
        let mut lu = SparseLu::<f64>::new(2, &col_ptr, &row_idx).unwrap();
        assert!(lu.factor(&[1.0, 1.0]).is_err());
    }

    /// A deterministic pseudo-random generator for test matrices.
    fn lcg(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*state >> 11) as f64) / ((1u64 << 53) as f64) - 0.5
    }

    /// A random structurally symmetric sparse matrix with a dominant diagonal, CSC.
    fn random_matrix(n: usize, seed: u64) -> (Vec<usize>, Vec<usize>, Vec<f64>) {
        let mut s = seed;
        let mut cols: Vec<Vec<usize>> = (0..n).map(|i| vec![i]).collect();
        for i in 0..n {
            for _ in 0..2 {
                let j = ((lcg(&mut s) + 0.5) * n as f64) as usize % n;
                if j != i {
                    cols[i].push(j);
                    cols[j].push(i);
                }
            }
        }
        let mut col_ptr = vec![0];
        let mut row_idx = Vec::new();
        let mut values = Vec::new();
        for (c, rows) in cols.iter_mut().enumerate() {
            rows.sort_unstable();
            rows.dedup();
            for &r in rows.iter() {
                row_idx.push(r);
                values.push(if r == c {
                    8.0 + lcg(&mut s)
                } else {
                    lcg(&mut s)
                });
            }
            col_ptr.push(row_idx.len());
        }
        (col_ptr, row_idx, values)
    }

    fn residual(col_ptr: &[usize], row_idx: &[usize], values: &[f64], x: &[f64], b: &[f64]) -> f64 {
        let mut r = b.to_vec();
        for c in 0..x.len() {
            for p in col_ptr[c]..col_ptr[c + 1] {
                r[row_idx[p]] -= values[p] * x[c];
            }
        }
        r.iter().fold(0.0f64, |m, v| m.max(v.abs()))
    }

    #[test]
    fn refactorization_matches_a_fresh_factorization() {
        let n = 200;
        let (col_ptr, row_idx, mut values) = random_matrix(n, 7);
        let mut lu = SparseLu::<f64>::new(n, &col_ptr, &row_idx).unwrap();
        lu.factor(&values).unwrap();
        let mut s = 99u64;
        for round in 0..5 {
            for v in values.iter_mut() {
                *v *= 1.0 + 0.2 * lcg(&mut s);
            }
            lu.factor(&values).unwrap();
            let b: Vec<f64> = (0..n).map(|i| (i as f64 + round as f64).sin()).collect();
            let mut x = b.clone();
            lu.solve_in_place(&mut x);
            assert!(residual(&col_ptr, &row_idx, &values, &x, &b) < 1e-12);
            // faer's own factors are stale after a refactorization: compare with a fresh solver
            // that solves through faer's triangular solves.
            let mut fresh = SparseLu::<f64>::new(n, &col_ptr, &row_idx).unwrap();
            fresh.factor(&values).unwrap();
            let mut z = b.clone();
            fresh.solve_with_faer(&mut z);
            for (a, c) in x.iter().zip(&z) {
                assert!((a - c).abs() < 1e-12, "{a} vs {c}");
            }
        }
        assert_eq!(
            lu.n_pivoting_factorizations(),
            1,
            "all refactorizations took the fast path"
        );
    }

    #[test]
    fn small_pivot_falls_back_to_pivoting() {
        // [[1, 2], [3, 4]] pivots on 3 (row 1); then make that pivot tiny.
        let col_ptr = [0, 2, 4];
        let row_idx = [0, 1, 0, 1];
        let mut lu = SparseLu::<f64>::new(2, &col_ptr, &row_idx).unwrap();
        lu.factor(&[1.0, 3.0, 2.0, 4.0]).unwrap();
        let before = lu.n_pivoting_factorizations();
        lu.factor(&[1.0, 1e-9, 2.0, 4.0]).unwrap();
        let mut b = [1.0 + 2.0, 1e-9 + 4.0];
        lu.solve_in_place(&mut b);
        assert!(
            (b[0] - 1.0).abs() < 1e-9 && (b[1] - 1.0).abs() < 1e-9,
            "{b:?}"
        );
        assert!(
            lu.n_pivoting_factorizations() > before,
            "a tiny pivot must trigger re-pivoting"
        );
    }

    #[test]
    fn complex_refactorization() {
        use num_complex::Complex64 as C;
        let col_ptr = [0, 2, 4];
        let row_idx = [0, 1, 0, 1];
        let a = [
            C::new(4.0, 1.0),
            C::new(1.0, 0.0),
            C::new(0.0, 1.0),
            C::new(3.0, -1.0),
        ];
        let mut lu = SparseLu::<C>::new(2, &col_ptr, &row_idx).unwrap();
        lu.factor(&a).unwrap();
        lu.factor(&a).unwrap();
        let x = [C::new(1.0, 2.0), C::new(-1.0, 0.5)];
        let mut b = [a[0] * x[0] + a[2] * x[1], a[1] * x[0] + a[3] * x[1]];
        lu.solve_in_place(&mut b);
        assert!((b[0] - x[0]).norm() < 1e-12 && (b[1] - x[1]).norm() < 1e-12);
        assert_eq!(lu.n_pivoting_factorizations(), 1);
    }

    #[test]
    fn a_partial_solve_completes_only_under_the_factors_and_pattern_that_filled_it() {
        use num_complex::Complex64 as C;
        use std::panic::{catch_unwind, AssertUnwindSafe};
        let n = 30;
        let (col_ptr, row_idx, re) = random_matrix(n, 5);
        let a: Vec<C> = re.iter().map(|&v| C::new(v, 0.1)).collect();
        let mut lu = SparseLu::<C>::new(n, &col_ptr, &row_idx).unwrap();
        lu.set_partial_pattern([2usize, 7], [2usize, 11]);
        lu.factor(&a).unwrap();
        let mut b = vec![C::new(0.0, 0.0); n];
        b[2] = C::new(1.0, 0.5);
        b[7] = C::new(-2.0, 0.0);
        let mut full = b.clone();
        lu.solve_in_place(&mut full);
        let mut work = PartialSolve::new(n);
        let refused = |lu: &SparseLu<C>, work: &mut PartialSolve<C>| {
            let mut x = b.clone();
            catch_unwind(AssertUnwindSafe(|| lu.complete_partial(&mut x, work))).is_err()
        };
        // Never filled.
        assert!(refused(&lu, &mut work));
        // Filled: a full solve in between uses its own workspace and changes nothing.
        let mut x = b.clone();
        lu.solve_partial(&mut x, &mut work);
        let mut other = b.clone();
        lu.solve_in_place(&mut other);
        lu.complete_partial(&mut x, &mut work);
        assert_eq!(x, full);
        // Completed once already.
        assert!(refused(&lu, &mut work));
        // Filled by solve_wanted, which does not scatter what completion needs.
        let mut x = b.clone();
        lu.solve_wanted(&mut x, &mut work);
        assert!(refused(&lu, &mut work));
        // Filled, then refactorized, or given a new pattern.
        let mut x = b.clone();
        lu.solve_partial(&mut x, &mut work);
        lu.factor(&a).unwrap();
        assert!(refused(&lu, &mut work));
        let mut x = b.clone();
        lu.solve_partial(&mut x, &mut work);
        lu.set_partial_pattern([2usize, 7], [2usize, 12]);
        assert!(refused(&lu, &mut work));
    }

    #[test]
    fn partial_solves_match_the_full_solve() {
        use num_complex::Complex64 as C;
        let n = 60;
        let (col_ptr, row_idx, re) = random_matrix(n, 7);
        let mut s = 99;
        let a: Vec<C> = re.iter().map(|&v| C::new(v, lcg(&mut s))).collect();
        let mut lu = SparseLu::<C>::new(n, &col_ptr, &row_idx).unwrap();
        // A pattern set before the first factorization is planned by it.
        let rows = [3usize, 17, 40];
        let wanted = [3usize, 5, 17, 59];
        lu.set_partial_pattern(rows, wanted);
        lu.factor(&a).unwrap();
        let mut b = vec![C::new(0.0, 0.0); n];
        for (k, &r) in rows.iter().enumerate() {
            b[r] = C::new(1.0 + k as f64, -0.5);
        }
        let mut full = b.clone();
        lu.solve_in_place(&mut full);
        let mut work = PartialSolve::new(n);
        let mut other = PartialSolve::new(n);
        let mut part = b.clone();
        // Whatever lies outside the pattern's rows is not read.
        part[0] = C::new(1e9, -7.0);
        part[41] = C::new(f64::NAN, 0.0);
        lu.solve_partial(&mut part, &mut work);
        for &c in &wanted {
            assert_eq!(part[c], full[c], "wanted entry {c}");
        }
        lu.complete_partial(&mut part, &mut work);
        assert_eq!(part, full);
        let mut once = b.clone();
        once[0] = C::new(-3.0, 1e12);
        lu.solve_from_pattern(&mut once);
        assert_eq!(once, full);
        // After a refactorization with other values (same pattern), and a new pattern.
        let a2: Vec<C> = a.iter().map(|v| v * C::new(1.1, 0.2)).collect();
        lu.factor(&a2).unwrap();
        assert_eq!(lu.n_pivoting_factorizations(), 1);
        lu.set_partial_pattern([8usize], [8usize, 30]);
        assert!(lu.in_partial_pattern(8, 30) && !lu.in_partial_pattern(3, 3));
        let mut b = vec![C::new(0.0, 0.0); n];
        b[8] = C::new(0.3, 2.0);
        let mut full = b.clone();
        lu.solve_in_place(&mut full);
        let mut part = b.clone();
        lu.solve_partial(&mut part, &mut work);
        assert_eq!((part[8], part[30]), (full[8], full[30]));
        let mut wanted_only = b.clone();
        lu.solve_wanted(&mut wanted_only, &mut other);
        assert_eq!((wanted_only[8], wanted_only[30]), (full[8], full[30]));
        lu.complete_partial(&mut part, &mut work);
        assert_eq!(part, full);
        assert!(residual_c(&col_ptr, &row_idx, &a2, &full, &b) < 1e-12);
        // Fresh pivots on the same values keep the pattern (the solve lists are refreshed,
        // not rebuilt, and a pattern set meanwhile is planned) and solve the same system
        // (faer's factorization rounds differently from the refactorization).
        lu.set_partial_pattern([8usize, 9], [30usize]);
        lu.factor_with_pivoting(&a2).unwrap();
        assert_eq!(lu.n_pivoting_factorizations(), 2);
        let mut again = b.clone();
        lu.solve_in_place(&mut again);
        assert!(residual_c(&col_ptr, &row_idx, &a2, &again, &b) < 1e-12);
        let mut part = b.clone();
        lu.solve_partial(&mut part, &mut work);
        assert_eq!(part[30], again[30]);
    }

    fn residual_c(
        col_ptr: &[usize],
        row_idx: &[usize],
        values: &[num_complex::Complex64],
        x: &[num_complex::Complex64],
        b: &[num_complex::Complex64],
    ) -> f64 {
        let mut r = b.to_vec();
        for c in 0..x.len() {
            for p in col_ptr[c]..col_ptr[c + 1] {
                r[row_idx[p]] -= values[p] * x[c];
            }
        }
        r.iter().map(|v| v.norm()).fold(0.0, f64::max)
    }
}

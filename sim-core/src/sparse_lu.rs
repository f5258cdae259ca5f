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

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::perm::PermRef;
use faer::sparse::linalg::amd;
use faer::sparse::linalg::lu::simplicial::{
    factorize_simplicial_numeric_lu, factorize_simplicial_numeric_lu_scratch, SimplicialLu,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::traits::ComplexField;

/// A refactorized pivot below this fraction of the largest entry of its column triggers a fresh
/// pivoting factorization.
pub const PIVOT_TOLERANCE: f64 = 1e-3;

/// The scalars the solver works with: real for the power flow, complex for the network.
pub trait LuScalar:
    ComplexField
    + Copy
    + std::ops::Mul<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Div<Output = Self>
    + std::ops::SubAssign
    + PartialEq
{
    /// Zero.
    const ZERO: Self;
    /// One.
    const ONE: Self;
    /// Magnitude.
    fn modulus(self) -> f64;
}

impl LuScalar for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    fn modulus(self) -> f64 {
        self.abs()
    }
}

impl LuScalar for num_complex::Complex64 {
    const ZERO: Self = num_complex::Complex64::new(0.0, 0.0);
    const ONE: Self = num_complex::Complex64::new(1.0, 0.0);
    fn modulus(self) -> f64 {
        self.norm()
    }
}

/// L and U in pivot order, as plain CSC arrays, for the refactorization fast path.
#[derive(Debug, Clone)]
struct Factors<T> {
    /// Strictly lower part of L (unit diagonal implied) as (pivot row, value) pairs.
    l_ptr: Vec<usize>,
    l: Vec<(usize, T)>,
    /// Strictly upper part of U as (row, value) pairs, rows ascending.
    u_ptr: Vec<usize>,
    u: Vec<(usize, T)>,
    /// Diagonal of U.
    diag: Vec<T>,
    /// Its reciprocals, for the solves.
    diag_inv: Vec<T>,
}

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

impl<T> Factors<T> {
    fn new() -> Self {
        Factors {
            l_ptr: Vec::new(),
            l: Vec::new(),
            u_ptr: Vec::new(),
            u: Vec::new(),
            diag: Vec::new(),
            diag_inv: Vec::new(),
        }
    }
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
    /// For each pivot column, the positions in `values` of its entries and their pivot rows.
    a_rows: Vec<usize>,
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

    /// Copies faer's factors into `self.factors` (strict parts sorted by row, diagonal apart) and
    /// maps every entry of A to its pivot row.
    fn extract_factors(&mut self) {
        let n = self.n;
        let f = &mut self.factors;
        let l = self.lu.l_factor_unsorted();
        let u = self.lu.u_factor_unsorted();
        f.l_ptr.clear();
        f.l.clear();
        f.u_ptr.clear();
        f.u.clear();
        f.diag.clear();
        f.l_ptr.push(0);
        f.u_ptr.push(0);
        let mut col: Vec<(usize, T)> = Vec::new();
        for j in 0..n {
            col.clear();
            col.extend(
                l.row_idx_of_col(j)
                    .zip(l.val_of_col(j).iter().copied())
                    .filter(|(r, _)| *r != j),
            );
            col.sort_unstable_by_key(|e| e.0);
            f.l.extend_from_slice(&col);
            f.l_ptr.push(f.l.len());
            col.clear();
            let mut d = T::ZERO;
            for (r, v) in u.row_idx_of_col(j).zip(u.val_of_col(j).iter().copied()) {
                if r == j {
                    d = v;
                } else {
                    col.push((r, v));
                }
            }
            col.sort_unstable_by_key(|e| e.0);
            f.u.extend_from_slice(&col);
            f.u_ptr.push(f.u.len());
            f.diag.push(d);
        }
        for (p, &r) in self.row_idx.iter().enumerate() {
            self.a_rows[p] = self.row_perm_inv[r];
        }
        // The unchecked solves rely on this.
        assert!(
            f.l.iter().chain(&f.u).all(|(r, _)| *r < n)
                && f.l_ptr.len() == n + 1
                && f.u_ptr.len() == n + 1
                && f.diag.len() == n,
            "factor indices out of range"
        );
        f.diag_inv.clear();
        f.diag_inv.extend(f.diag.iter().map(|d| T::ONE / *d));
    }

    /// Recomputes L and U with the current pattern and pivots. Returns false (leaving the
    /// factors invalid) when a pivot is too small or not finite.
    fn refactor(&mut self, values: &[T]) -> bool {
        let n = self.n;
        let f = &mut self.factors;
        let x = &mut self.work;
        for j in 0..n {
            let c = self.col_perm[j];
            for p in self.col_ptr[c]..self.col_ptr[c + 1] {
                x[self.a_rows[p]] = values[p];
            }
            for q in f.u_ptr[j]..f.u_ptr[j + 1] {
                let k = f.u[q].0;
                let ukj = x[k];
                x[k] = T::ZERO;
                f.u[q].1 = ukj;
                for m in f.l_ptr[k]..f.l_ptr[k + 1] {
                    let (r, l) = f.l[m];
                    x[r] -= l * ukj;
                }
            }
            let pivot = x[j];
            x[j] = T::ZERO;
            let mut largest = 0.0f64;
            for m in f.l_ptr[j]..f.l_ptr[j + 1] {
                largest = largest.max(x[f.l[m].0].modulus());
            }
            let pm = pivot.modulus();
            if !(pm.is_finite() && pm > 0.0 && pm >= PIVOT_TOLERANCE * largest) {
                // Leave the work vector clean for the next use.
                for m in f.l_ptr[j]..f.l_ptr[j + 1] {
                    x[f.l[m].0] = T::ZERO;
                }
                self.factored = false;
                return false;
            }
            f.diag[j] = pivot;
            f.diag_inv[j] = T::ONE / pivot;
            for m in f.l_ptr[j]..f.l_ptr[j + 1] {
                let r = f.l[m].0;
                f.l[m].1 = x[r] * f.diag_inv[j];
                x[r] = T::ZERO;
            }
        }
        true
    }

    /// Solves `A x = rhs` in place with the last factorization.
    ///
    /// # Panics
    /// If no factorization succeeded yet, or `rhs.len() != n`.
    #[track_caller]
    pub fn solve_in_place(&mut self, rhs: &mut [T]) {
        assert!(self.factored, "solve before a successful factorization");
        assert_eq!(rhs.len(), self.n);
        let n = self.n;
        let f = &self.factors;
        let z = &mut self.work;
        // P A Q = L U: z = P b, L U z' = z, x = Q z'.
        for (zj, &r) in z.iter_mut().zip(&self.row_perm) {
            *zj = rhs[r];
        }
        // SAFETY: every row index stored in `f.l` and `f.u` is below `n` (they come from faer's
        // factors of an n x n matrix, see `extract_factors`), `z.len() == n`, and the pointer
        // arrays have n + 1 entries bounding `f.l` / `f.u`. This loop is the simulator's hot
        // path, where the bounds checks cost about a third of the time.
        #[allow(unsafe_code)]
        unsafe {
            for j in 0..n {
                let zj = *z.get_unchecked(j);
                // Right-hand sides are often sparse (network injections at generator buses only).
                if zj == T::ZERO {
                    continue;
                }
                let (a, b) = (*f.l_ptr.get_unchecked(j), *f.l_ptr.get_unchecked(j + 1));
                for &(r, l) in f.l.get_unchecked(a..b) {
                    *z.get_unchecked_mut(r) -= l * zj;
                }
            }
            for j in (0..n).rev() {
                let zj = *z.get_unchecked(j) * *f.diag_inv.get_unchecked(j);
                *z.get_unchecked_mut(j) = zj;
                let (a, b) = (*f.u_ptr.get_unchecked(j), *f.u_ptr.get_unchecked(j + 1));
                for &(r, u) in f.u.get_unchecked(a..b) {
                    *z.get_unchecked_mut(r) -= u * zj;
                }
            }
        }
        for (zj, &c) in z.iter_mut().zip(&self.col_perm) {
            rhs[c] = *zj;
            *zj = T::ZERO;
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
}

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

    /// Runs the updates `z[target] -= value * z[source]` in order (the triangular solves).
    ///
    /// # Safety
    /// Every `target` and `source` must be below `z.len()`.
    #[doc(hidden)]
    #[allow(unsafe_code)]
    #[inline]
    unsafe fn apply_updates(z: &mut [Self], updates: &[Update<Self>]) {
        for op in updates {
            // SAFETY: the caller guarantees the indices are in range.
            unsafe {
                let zs = *z.get_unchecked(op.source as usize);
                *z.get_unchecked_mut(op.target as usize) -= op.value * zs;
            }
        }
    }

    /// `out[col] = z[pos] * d[pos]` for every `(pos, col)` (the end of a solve).
    ///
    /// # Safety
    /// Every `pos` must be below `z.len()` and `d.len()`, every `col` below `out.len()`.
    #[doc(hidden)]
    #[allow(unsafe_code)]
    #[inline]
    unsafe fn scatter_scaled(out: &mut [Self], z: &[Self], d: &[Self], pairs: &[(u32, u32)]) {
        for &(pos, col) in pairs {
            // SAFETY: the caller guarantees the indices are in range.
            unsafe {
                *out.get_unchecked_mut(col as usize) =
                    *z.get_unchecked(pos as usize) * *d.get_unchecked(pos as usize);
            }
        }
    }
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

    /// The complex kernel with SSE2 (part of every x86-64): one 128-bit register per complex
    /// number instead of the shuffles the compiler generates for `Complex64` arithmetic. The
    /// operations are those of `z_t - v * z_s` in `num_complex` (`re = vr zr - vi zi`,
    /// `im = vr zi + vi zr`, then the subtraction), so the bits are the same as elsewhere.
    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    #[inline]
    unsafe fn apply_updates(z: &mut [Self], updates: &[Update<Self>]) {
        use std::arch::x86_64::{
            _mm_add_pd, _mm_loadu_pd, _mm_mul_pd, _mm_set_pd, _mm_shuffle_pd, _mm_storeu_pd,
            _mm_sub_pd, _mm_unpackhi_pd, _mm_unpacklo_pd, _mm_xor_pd,
        };
        let zp = z.as_mut_ptr().cast::<f64>();
        // SAFETY: SSE2 is always present on x86-64; `Complex64` is two f64 (re, im) in this
        // order (`repr(C)`); the caller guarantees the indices are in range.
        unsafe {
            // Flips the sign of the low lane: (-a, b).
            let flip_low = _mm_set_pd(0.0, -0.0);
            for op in updates {
                let zs = _mm_loadu_pd(zp.add(2 * op.source as usize));
                let v = _mm_loadu_pd((&raw const op.value).cast::<f64>());
                let v_re = _mm_unpacklo_pd(v, v);
                let v_im = _mm_xor_pd(_mm_unpackhi_pd(v, v), flip_low);
                let zs_swapped = _mm_shuffle_pd::<1>(zs, zs);
                let product = _mm_add_pd(_mm_mul_pd(v_re, zs), _mm_mul_pd(v_im, zs_swapped));
                let t = zp.add(2 * op.target as usize);
                _mm_storeu_pd(t, _mm_sub_pd(_mm_loadu_pd(t), product));
            }
        }
    }

    /// The scaled scatter with SSE2, with `num_complex`'s operations (`re = zr dr - zi di`,
    /// `im = zr di + zi dr`), so the same bits.
    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    #[inline]
    unsafe fn scatter_scaled(out: &mut [Self], z: &[Self], d: &[Self], pairs: &[(u32, u32)]) {
        use std::arch::x86_64::{
            _mm_add_pd, _mm_loadu_pd, _mm_mul_pd, _mm_set_pd, _mm_shuffle_pd, _mm_storeu_pd,
            _mm_unpackhi_pd, _mm_unpacklo_pd, _mm_xor_pd,
        };
        let (op, zp, dp) = (
            out.as_mut_ptr().cast::<f64>(),
            z.as_ptr().cast::<f64>(),
            d.as_ptr().cast::<f64>(),
        );
        // SAFETY: as in `apply_updates`; the caller guarantees the indices are in range.
        unsafe {
            let flip_low = _mm_set_pd(0.0, -0.0);
            for &(pos, col) in pairs {
                let zv = _mm_loadu_pd(zp.add(2 * pos as usize));
                let dv = _mm_loadu_pd(dp.add(2 * pos as usize));
                let by_re = _mm_mul_pd(zv, _mm_unpacklo_pd(dv, dv));
                let by_im = _mm_mul_pd(_mm_shuffle_pd::<1>(zv, zv), _mm_unpackhi_pd(dv, dv));
                let product = _mm_add_pd(by_re, _mm_xor_pd(by_im, flip_low));
                _mm_storeu_pd(op.add(2 * col as usize), product);
            }
        }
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
    /// The solves as flat update lists `z[target] -= value * z[source]`: the entries of L in
    /// column order, then those of U in descending column order, each scaled by its column's
    /// `1 / U_jj` (the division of `z_j` itself waits for the final scatter). Network factors
    /// have about two entries per column, so a loop over columns spends most of its time on
    /// column bookkeeping; one loop over entries does not.
    forward: Vec<Update<T>>,
    backward: Vec<Update<T>>,
    /// For each update, its entry in `l` / `u` (to refresh the values after a refactorization).
    forward_entry: Vec<u32>,
    backward_entry: Vec<u32>,
    /// The pattern the solve lists were built for: the row order, `l_ptr` then `u_ptr`, and
    /// the rows of `l` then `u`.
    pattern_row_perm: Vec<usize>,
    pattern_ptrs: Vec<usize>,
    pattern_rows: Vec<usize>,
}

/// One entry of a triangular solve: `z[target] -= value * z[source]`.
#[doc(hidden)]
#[derive(Debug, Clone, Copy)]
pub struct Update<T> {
    target: u32,
    source: u32,
    value: T,
}

/// The plan of a partial solve (see [`SparseLu::set_partial_pattern`]), in pivot positions.
#[derive(Debug, Clone)]
struct Partial<T> {
    /// The pattern as given: rows where the right-hand side may be non-zero, and the solution
    /// entries wanted.
    rhs_rows: Vec<bool>,
    wanted: Vec<bool>,
    /// Positions the forward solve can reach from `rhs_rows`, and the positions the wanted
    /// entries depend on in the back substitution (work space while planning).
    reach: Vec<bool>,
    needed: Vec<bool>,
    /// Positions of the reach and the needed set whose row is one of `rhs_rows` (loaded from
    /// the right-hand side), and the others (set to zero: the right-hand side vanishes there).
    gather: Vec<(u32, u32)>,
    gather_zero: Vec<u32>,
    /// The forward updates whose source is in the reach, the backward updates whose target is
    /// needed, and the remaining backward updates (for completing the solution), each with
    /// its index in the full lists.
    forward: Vec<Update<T>>,
    forward_from: Vec<u32>,
    backward: Vec<Update<T>>,
    backward_from: Vec<u32>,
    rest: Vec<Update<T>>,
    rest_from: Vec<u32>,
    /// Needed positions with their columns, and the others.
    scatter: Vec<(u32, u32)>,
    scatter_rest: Vec<(u32, u32)>,
    /// The wanted positions with their columns (a subset of `scatter`).
    scatter_wanted: Vec<(u32, u32)>,
    /// Positions neither reached nor needed (zero in the forward solution).
    rest_zero: Vec<u32>,
    /// Whether a pattern is set, and whether the lists match the present factors' pattern.
    set: bool,
    planned: bool,
}

/// Empties `v` and makes room for `capacity` entries (allocating only when it has less).
fn empty_with_capacity<T>(v: &mut Vec<T>, capacity: usize) {
    v.clear();
    v.reserve(capacity);
}

impl<T: LuScalar> Partial<T> {
    fn new(n: usize) -> Self {
        Partial {
            rhs_rows: vec![false; n],
            wanted: vec![false; n],
            reach: vec![false; n],
            needed: vec![false; n],
            gather: Vec::new(),
            gather_zero: Vec::new(),
            forward: Vec::new(),
            forward_from: Vec::new(),
            backward: Vec::new(),
            backward_from: Vec::new(),
            rest: Vec::new(),
            rest_from: Vec::new(),
            scatter: Vec::new(),
            scatter_rest: Vec::new(),
            scatter_wanted: Vec::new(),
            rest_zero: Vec::new(),
            set: false,
            planned: false,
        }
    }

    /// Builds the lists for factors `f` with the row permutation (and its inverse) and the
    /// inverse column permutation. Allocates only the first time (every list gets the
    /// capacity of its full counterpart).
    fn plan(
        &mut self,
        f: &Factors<T>,
        row_perm: &[usize],
        row_perm_inv: &[usize],
        col_perm: &[usize],
        col_perm_inv: &[usize],
    ) {
        let n = self.reach.len();
        self.reach.iter_mut().for_each(|r| *r = false);
        self.needed.iter_mut().for_each(|r| *r = false);
        for (row, _) in self.rhs_rows.iter().enumerate().filter(|(_, &on)| on) {
            self.reach[row_perm_inv[row]] = true;
        }
        for (col, _) in self.wanted.iter().enumerate().filter(|(_, &on)| on) {
            self.needed[col_perm_inv[col]] = true;
        }
        // The forward list runs by level, so a source's own updates all come before it is
        // used: one pass closes the reach.
        empty_with_capacity(&mut self.forward, f.forward.len());
        empty_with_capacity(&mut self.forward_from, f.forward.len());
        for (k, op) in f.forward.iter().enumerate() {
            if self.reach[op.source as usize] {
                self.reach[op.target as usize] = true;
                self.forward.push(*op);
                self.forward_from.push(k as u32);
            }
        }
        // The back substitution of a needed position reads the positions of its row of U.
        // The backward list runs by level from the last position, and an update's source is
        // a level above its target, so one pass over the list in reverse marks a position
        // needed before any update that reads from it is visited.
        for op in f.backward.iter().rev() {
            if self.needed[op.target as usize] {
                self.needed[op.source as usize] = true;
            }
        }
        empty_with_capacity(&mut self.backward, f.backward.len());
        empty_with_capacity(&mut self.backward_from, f.backward.len());
        empty_with_capacity(&mut self.rest, f.backward.len());
        empty_with_capacity(&mut self.rest_from, f.backward.len());
        for (k, op) in f.backward.iter().enumerate() {
            if self.needed[op.target as usize] {
                self.backward.push(*op);
                self.backward_from.push(k as u32);
            } else {
                self.rest.push(*op);
                self.rest_from.push(k as u32);
            }
        }
        empty_with_capacity(&mut self.gather, n);
        empty_with_capacity(&mut self.gather_zero, n);
        empty_with_capacity(&mut self.scatter, n);
        empty_with_capacity(&mut self.scatter_rest, n);
        empty_with_capacity(&mut self.scatter_wanted, n);
        empty_with_capacity(&mut self.rest_zero, n);
        for j in 0..n {
            if self.reach[j] || self.needed[j] {
                if self.rhs_rows[row_perm[j]] {
                    self.gather.push((j as u32, row_perm[j] as u32));
                } else {
                    self.gather_zero.push(j as u32);
                }
            }
            if self.needed[j] {
                self.scatter.push((j as u32, col_perm[j] as u32));
                if self.wanted[col_perm[j]] {
                    self.scatter_wanted.push((j as u32, col_perm[j] as u32));
                }
            } else {
                self.scatter_rest.push((j as u32, col_perm[j] as u32));
                if !self.reach[j] {
                    self.rest_zero.push(j as u32);
                }
            }
        }
        self.planned = true;
    }

    /// Loads the pattern's rows of `rhs` into `z` and zeroes the other positions the partial
    /// solve touches (and, with `all`, every other position too).
    #[inline]
    fn load(&self, z: &mut [T], rhs: &[T], all: bool) {
        let n = self.reach.len();
        assert!(
            z.len() == n && rhs.len() == n,
            "vectors must have n entries"
        );
        let rest: &[u32] = if all { &self.rest_zero } else { &[] };
        // SAFETY: the plan's positions and rows are below n (see `plan`), and both vectors
        // have n entries (checked above). On the hot path, where bounds checks measured 3 %.
        #[allow(unsafe_code)]
        unsafe {
            for &(j, r) in &self.gather {
                *z.get_unchecked_mut(j as usize) = *rhs.get_unchecked(r as usize);
            }
            for &j in self.gather_zero.iter().chain(rest) {
                *z.get_unchecked_mut(j as usize) = T::ZERO;
            }
        }
    }

    /// Copies the values of refactorized factors into the lists (same pattern).
    fn refresh(&mut self, f: &Factors<T>) {
        for (op, &k) in self.forward.iter_mut().zip(&self.forward_from) {
            op.value = f.forward[k as usize].value;
        }
        for (op, &k) in self.backward.iter_mut().zip(&self.backward_from) {
            op.value = f.backward[k as usize].value;
        }
        for (op, &k) in self.rest.iter_mut().zip(&self.rest_from) {
            op.value = f.backward[k as usize].value;
        }
    }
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
            forward: Vec::new(),
            backward: Vec::new(),
            forward_entry: Vec::new(),
            backward_entry: Vec::new(),
            pattern_row_perm: Vec::new(),
            pattern_ptrs: Vec::new(),
            pattern_rows: Vec::new(),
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

/// The caller's workspace of a partial solve: [`SparseLu::solve_partial`] fills it,
/// [`SparseLu::complete_partial`] consumes it. Between the two, other solves (which use their
/// own workspace) are harmless; completing a workspace that no `solve_partial` filled under the
/// factors and pattern in force panics instead of returning wrong numbers.
#[derive(Debug, Clone)]
pub struct PartialSolve<T> {
    z: Vec<T>,
    /// The epoch of the `solve_partial` that filled it, until it is completed.
    filled: Option<u64>,
}

impl<T: LuScalar> PartialSolve<T> {
    /// A workspace for an `n x n` system.
    pub fn new(n: usize) -> Self {
        PartialSolve {
            z: vec![T::ZERO; n],
            filled: None,
        }
    }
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
        // Fresh pivots on the same values (every episode's reset) give the same pattern: the
        // solve lists then only need the new values.
        let same_pattern = f.pattern_row_perm == self.row_perm
            && f.pattern_rows.len() == f.l.len() + f.u.len()
            && f.pattern_ptrs.len() == 2 * (n + 1)
            && f.pattern_ptrs[..=n] == f.l_ptr[..]
            && f.pattern_ptrs[n + 1..] == f.u_ptr[..]
            && f.l
                .iter()
                .chain(&f.u)
                .zip(&f.pattern_rows)
                .all(|((r, _), &p)| *r == p);
        if same_pattern && f.forward.len() == f.l.len() {
            self.refresh_updates();
            if self.partial.set && !self.partial.planned {
                self.plan_partial();
            }
            return;
        }
        f.pattern_row_perm.clone_from(&self.row_perm);
        f.pattern_ptrs.clear();
        f.pattern_ptrs.extend(f.l_ptr.iter().chain(&f.u_ptr));
        f.pattern_rows.clear();
        f.pattern_rows
            .extend(f.l.iter().chain(&f.u).map(|(r, _)| *r));
        assert!(
            u32::try_from(n).is_ok(),
            "matrix too large for the solve lists"
        );
        // Level scheduling: an update can run once its source is final, which takes one level
        // more than the last update of that source. Sorting the updates by the level of their
        // source puts independent updates next to each other, so the processor overlaps them
        // instead of waiting on each store in turn (with AMD's post-order, the parent of
        // column j is usually j + 1, and column order is one long dependency chain). Within a
        // level the updates go by target, then source (the order each target's updates come
        // in is the column order's, so the bits are the same): the updates of one target sit
        // together, which measured faster than grouping by source.
        let mut level = vec![0u32; n];
        let mut order: Vec<(u32, u32, u32, u32)> = Vec::with_capacity(f.l.len());
        for j in 0..n {
            for q in f.l_ptr[j]..f.l_ptr[j + 1] {
                let r = f.l[q].0;
                level[r] = level[r].max(level[j] + 1);
                order.push((level[j], r as u32, j as u32, q as u32));
            }
        }
        order.sort_unstable();
        f.forward.clear();
        f.forward_entry.clear();
        for &(_, _, j, q) in &order {
            let (r, v) = f.l[q as usize];
            f.forward.push(Update {
                target: r as u32,
                source: j,
                value: v,
            });
            f.forward_entry.push(q);
        }
        level.iter_mut().for_each(|l| *l = 0);
        order.clear();
        for j in (0..n).rev() {
            for q in f.u_ptr[j]..f.u_ptr[j + 1] {
                let r = f.u[q].0;
                level[r] = level[r].max(level[j] + 1);
                // Descending columns within a level, as the column-oriented solve would go.
                order.push((level[j], r as u32, (n - 1 - j) as u32, q as u32));
            }
        }
        order.sort_unstable();
        f.backward.clear();
        f.backward_entry.clear();
        for &(_, _, jr, q) in &order {
            let j = n - 1 - jr as usize;
            let (r, v) = f.u[q as usize];
            f.backward.push(Update {
                target: r as u32,
                source: j as u32,
                value: v * f.diag_inv[j],
            });
            f.backward_entry.push(q);
        }
        self.partial.planned = false;
        if self.partial.set {
            self.plan_partial();
        }
    }

    /// Plans the partial solves for the present factors.
    fn plan_partial(&mut self) {
        self.partial.plan(
            &self.factors,
            &self.row_perm,
            &self.row_perm_inv,
            &self.col_perm,
            &self.col_perm_inv,
        );
    }

    /// Writes the values of the present factors into the solve lists (same pattern).
    fn refresh_updates(&mut self) {
        self.refresh_full_updates();
        if self.partial.planned {
            self.partial.refresh(&self.factors);
        }
    }

    fn refresh_full_updates(&mut self) {
        let f = &mut self.factors;
        for (op, &q) in f.forward.iter_mut().zip(&f.forward_entry) {
            op.value = f.l[q as usize].1;
        }
        for (op, &q) in f.backward.iter_mut().zip(&f.backward_entry) {
            op.value = f.u[q as usize].1 * f.diag_inv[op.source as usize];
        }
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
        self.refresh_updates();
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

    /// Sets the pattern of [`SparseLu::solve_partial`]: right-hand sides that vanish outside
    /// `rhs_rows`, of which only the solution entries `wanted` are needed at once. Planning
    /// allocates only the first time.
    ///
    /// # Panics
    /// An index out of range.
    pub fn set_partial_pattern(
        &mut self,
        rhs_rows: impl IntoIterator<Item = usize>,
        wanted: impl IntoIterator<Item = usize>,
    ) {
        let p = &mut self.partial;
        p.rhs_rows.iter_mut().for_each(|r| *r = false);
        p.wanted.iter_mut().for_each(|r| *r = false);
        for r in rhs_rows {
            p.rhs_rows[r] = true;
        }
        for c in wanted {
            p.wanted[c] = true;
        }
        p.set = true;
        p.planned = false;
        self.epoch += 1;
        if self.factored {
            self.plan_partial();
        }
    }

    /// The rows of the right-hand-side pattern, ascending.
    pub fn partial_rows(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.n).filter(|&r| self.partial.set && self.partial.rhs_rows[r])
    }

    /// Whether row `r` is in the right-hand-side pattern and entry `c` among the wanted ones.
    pub fn in_partial_pattern(&self, r: usize, c: usize) -> bool {
        self.partial.set && self.partial.rhs_rows[r] && self.partial.wanted[c]
    }

    /// The preconditions of the partial solves.
    #[track_caller]
    fn check_partial(&self, len: usize) {
        assert!(self.factored, "solve before a successful factorization");
        assert!(self.partial.planned, "partial solve without a pattern");
        assert_eq!(len, self.n);
    }

    /// Solves `A x = rhs` for a right-hand side that vanishes outside the pattern's rows
    /// (`rhs` is read only at those rows, whatever it holds elsewhere), writing only the
    /// wanted entries of `x` (and those they depend on) into `rhs`; the others keep their
    /// input values until [`SparseLu::complete_partial`] with the same `work`. On the 300-bus
    /// network with generator injections this does about two thirds of a full solve's work.
    ///
    /// # Panics
    /// Without a pattern or a successful factorization, or if `rhs.len() != n`.
    #[track_caller]
    pub fn solve_partial(&self, rhs: &mut [T], work: &mut PartialSolve<T>) {
        self.solve_partial_into(rhs, &mut work.z, true);
        work.filled = Some(self.epoch);
    }

    #[track_caller]
    fn solve_partial_into(&self, rhs: &mut [T], z: &mut [T], all_needed: bool) {
        self.check_partial(rhs.len());
        let p = &self.partial;
        p.load(z, rhs, false);
        // SAFETY: the plan's positions and columns are below n (see `Partial::plan`), its
        // update lists are subsets of the full ones (indices below n), and `z`, `rhs` and the
        // diagonal have n entries (`load` checked `z`).
        #[allow(unsafe_code)]
        unsafe {
            T::apply_updates(z, &p.forward);
            T::apply_updates(z, &p.backward);
            let scatter = if all_needed {
                &p.scatter
            } else {
                &p.scatter_wanted
            };
            T::scatter_scaled(rhs, z, &self.factors.diag_inv, scatter);
        }
    }

    /// [`SparseLu::solve_partial`] and [`SparseLu::complete_partial`] in one pass: the full
    /// solution for a right-hand side that vanishes outside the pattern's rows (read only
    /// there), bit for bit what the two give.
    ///
    /// # Panics
    /// Without a pattern or a successful factorization, or if `rhs.len() != n`.
    #[track_caller]
    pub fn solve_from_pattern(&mut self, rhs: &mut [T]) {
        self.check_partial(rhs.len());
        let p = &self.partial;
        let f = &self.factors;
        let z = &mut self.solve_work;
        p.load(z, rhs, true);
        // SAFETY: as in `solve_partial`; the full backward list's indices are below n too.
        #[allow(unsafe_code)]
        unsafe {
            T::apply_updates(z, &p.forward);
            T::apply_updates(z, &f.backward);
            T::scatter_scaled(rhs, z, &f.diag_inv, &p.scatter);
            T::scatter_scaled(rhs, z, &f.diag_inv, &p.scatter_rest);
        }
    }

    /// [`SparseLu::solve_partial`] that writes only the wanted entries into `rhs` (not the
    /// others it computed on the way), for a solution that will not be completed (`work`
    /// cannot be completed afterwards).
    ///
    /// # Panics
    /// Without a pattern or a successful factorization, or if `rhs.len() != n`.
    #[track_caller]
    pub fn solve_wanted(&self, rhs: &mut [T], work: &mut PartialSolve<T>) {
        self.solve_partial_into(rhs, &mut work.z, false);
        work.filled = None;
    }

    /// Writes the remaining entries of the [`SparseLu::solve_partial`] that filled `work` into
    /// `x` (the wanted ones are left alone): `x` then holds the full solution, bit for bit what
    /// [`SparseLu::solve_in_place`] gives. Consumes `work`.
    ///
    /// # Panics
    /// If no `solve_partial` filled `work` under the factors and pattern in force (none at
    /// all, a `solve_wanted` since, a refactorization or a new pattern since, or already
    /// completed), or if `x.len() != n`.
    #[track_caller]
    pub fn complete_partial(&self, x: &mut [T], work: &mut PartialSolve<T>) {
        self.check_partial(x.len());
        assert!(
            work.filled == Some(self.epoch),
            "complete_partial needs the workspace of a solve_partial under the factors and pattern in force"
        );
        work.filled = None;
        let p = &self.partial;
        let z = &mut work.z;
        assert_eq!(z.len(), self.n, "a workspace of another size");
        // Positions outside the reach and the needed set were not loaded: they are zero.
        for &j in &p.rest_zero {
            z[j as usize] = T::ZERO;
        }
        // SAFETY: as in `solve_partial`; `z` has n entries (checked above).
        #[allow(unsafe_code)]
        unsafe {
            T::apply_updates(z, &p.rest);
            T::scatter_scaled(x, z, &self.factors.diag_inv, &p.scatter_rest);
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

    /// Random complex numbers over many magnitudes, with signed zeros and exact integers mixed
    /// in (where the order of operations shows first).
    fn random_complex(rng: &mut rand_chacha::ChaCha8Rng, n: usize) -> Vec<num_complex::Complex64> {
        use rand_chacha::rand_core::RngCore;
        let part = |rng: &mut rand_chacha::ChaCha8Rng| {
            let r = rng.next_u64();
            match r % 8 {
                0 => 0.0,
                1 => -0.0,
                2 => ((r >> 8) % 7) as f64 - 3.0,
                _ => {
                    let mantissa = (r >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
                    mantissa * 10f64.powi(((r >> 3) % 13) as i32 - 6)
                }
            }
        };
        (0..n)
            .map(|_| num_complex::Complex64::new(part(rng), part(rng)))
            .collect()
    }

    /// The SSE2 kernels give the bits of the scalar `num_complex` arithmetic.
    #[test]
    fn complex_kernels_match_the_scalar_arithmetic_bit_for_bit() {
        use rand_chacha::rand_core::{RngCore, SeedableRng};
        type C = num_complex::Complex64;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let n = 64;
        let same = |a: &[C], b: &[C]| {
            a.iter()
                .zip(b)
                .all(|(x, y)| x.re.to_bits() == y.re.to_bits() && x.im.to_bits() == y.im.to_bits())
        };
        for _ in 0..200 {
            let z0 = random_complex(&mut rng, n);
            let values = random_complex(&mut rng, 300);
            let updates: Vec<Update<C>> = values
                .iter()
                .map(|&value| Update {
                    target: (rng.next_u32() % n as u32),
                    source: (rng.next_u32() % n as u32),
                    value,
                })
                .collect();
            let mut kernel = z0.clone();
            // SAFETY: every index is below n.
            #[allow(unsafe_code)]
            unsafe {
                <C as LuScalar>::apply_updates(&mut kernel, &updates);
            }
            let mut scalar = z0.clone();
            for u in &updates {
                let zs = scalar[u.source as usize];
                scalar[u.target as usize] -= u.value * zs;
            }
            assert!(same(&kernel, &scalar), "apply_updates");
            let d = random_complex(&mut rng, n);
            let pairs: Vec<(u32, u32)> = (0..n as u32)
                .map(|col| (rng.next_u32() % n as u32, col))
                .collect();
            let mut out_kernel = vec![C::new(0.0, 0.0); n];
            // SAFETY: every index is below n.
            #[allow(unsafe_code)]
            unsafe {
                <C as LuScalar>::scatter_scaled(&mut out_kernel, &scalar, &d, &pairs);
            }
            let mut out_scalar = vec![C::new(0.0, 0.0); n];
            for &(pos, col) in &pairs {
                out_scalar[col as usize] = scalar[pos as usize] * d[pos as usize];
            }
            assert!(same(&out_kernel, &out_scalar), "scatter_scaled");
        }
    }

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

//! Our copy of the factors in pivot order, their solve lists in level order, and the
//! refactorization on known pivots (the fast path of every factorization after the first).

use super::kernels::{LuScalar, Update};
use super::{SparseLu, PIVOT_TOLERANCE};

/// L and U in pivot order, as plain CSC arrays, for the refactorization fast path.
#[derive(Debug, Clone)]
pub(super) struct Factors<T> {
    /// Strictly lower part of L (unit diagonal implied) as (pivot row, value) pairs.
    pub(super) l_ptr: Vec<usize>,
    pub(super) l: Vec<(usize, T)>,
    /// Strictly upper part of U as (row, value) pairs, rows ascending.
    pub(super) u_ptr: Vec<usize>,
    pub(super) u: Vec<(usize, T)>,
    /// Diagonal of U.
    pub(super) diag: Vec<T>,
    /// Its reciprocals, for the solves.
    pub(super) diag_inv: Vec<T>,
    /// The solves as flat update lists `z[target] -= value * z[source]`: the entries of L in
    /// column order, then those of U in descending column order, each scaled by its column's
    /// `1 / U_jj` (the division of `z_j` itself waits for the final scatter). Network factors
    /// have about two entries per column, so a loop over columns spends most of its time on
    /// column bookkeeping; one loop over entries does not.
    pub(super) forward: Vec<Update<T>>,
    pub(super) backward: Vec<Update<T>>,
    /// For each update, its entry in `l` / `u` (to refresh the values after a refactorization).
    pub(super) forward_entry: Vec<u32>,
    pub(super) backward_entry: Vec<u32>,
    /// The pattern the solve lists were built for: the row order, `l_ptr` then `u_ptr`, and
    /// the rows of `l` then `u`.
    pub(super) pattern_row_perm: Vec<usize>,
    pub(super) pattern_ptrs: Vec<usize>,
    pub(super) pattern_rows: Vec<usize>,
}

impl<T> Factors<T> {
    pub(super) fn new() -> Self {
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

impl<T: LuScalar> SparseLu<T> {
    /// Copies faer's factors into `self.factors` (strict parts sorted by row, diagonal apart) and
    /// maps every entry of A to its pivot row.
    pub(super) fn extract_factors(&mut self) {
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
    pub(super) fn plan_partial(&mut self) {
        self.partial.plan(
            &self.factors,
            &self.row_perm,
            &self.row_perm_inv,
            &self.col_perm,
            &self.col_perm_inv,
        );
    }

    /// Writes the values of the present factors into the solve lists (same pattern).
    pub(super) fn refresh_updates(&mut self) {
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
    pub(super) fn refactor(&mut self, values: &[T]) -> bool {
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
}

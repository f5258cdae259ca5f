//! Partial solves: right-hand sides that vanish outside a known set of rows, of which only
//! some solution entries are needed at once; the rest completes later from the caller's
//! workspace, which the types keep from being completed under other factors.

use super::factors::Factors;
use super::kernels::{LuScalar, Update};
use super::SparseLu;

/// The plan of a partial solve (see [`SparseLu::set_partial_pattern`]), in pivot positions.
#[derive(Debug, Clone)]
pub(super) struct Partial<T> {
    /// The pattern as given: rows where the right-hand side may be non-zero, and the solution
    /// entries wanted.
    pub(super) rhs_rows: Vec<bool>,
    pub(super) wanted: Vec<bool>,
    /// Positions the forward solve can reach from `rhs_rows`, and the positions the wanted
    /// entries depend on in the back substitution (work space while planning).
    pub(super) reach: Vec<bool>,
    pub(super) needed: Vec<bool>,
    /// Positions of the reach and the needed set whose row is one of `rhs_rows` (loaded from
    /// the right-hand side), and the others (set to zero: the right-hand side vanishes there).
    pub(super) gather: Vec<(u32, u32)>,
    pub(super) gather_zero: Vec<u32>,
    /// The forward updates whose source is in the reach, the backward updates whose target is
    /// needed, and the remaining backward updates (for completing the solution), each with
    /// its index in the full lists.
    pub(super) forward: Vec<Update<T>>,
    pub(super) forward_from: Vec<u32>,
    pub(super) backward: Vec<Update<T>>,
    pub(super) backward_from: Vec<u32>,
    pub(super) rest: Vec<Update<T>>,
    pub(super) rest_from: Vec<u32>,
    /// Needed positions with their columns, and the others.
    pub(super) scatter: Vec<(u32, u32)>,
    pub(super) scatter_rest: Vec<(u32, u32)>,
    /// The wanted positions with their columns (a subset of `scatter`).
    pub(super) scatter_wanted: Vec<(u32, u32)>,
    /// Positions neither reached nor needed (zero in the forward solution).
    pub(super) rest_zero: Vec<u32>,
    /// Whether a pattern is set, and whether the lists match the present factors' pattern.
    pub(super) set: bool,
    pub(super) planned: bool,
}

/// Empties `v` and makes room for `capacity` entries (allocating only when it has less).
fn empty_with_capacity<T>(v: &mut Vec<T>, capacity: usize) {
    v.clear();
    v.reserve(capacity);
}

impl<T: LuScalar> Partial<T> {
    pub(super) fn new(n: usize) -> Self {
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
    pub(super) fn plan(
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
    pub(super) fn load(&self, z: &mut [T], rhs: &[T], all: bool) {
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
    pub(super) fn refresh(&mut self, f: &Factors<T>) {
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

/// The caller's workspace of a partial solve: [`SparseLu::solve_partial`] fills it,
/// [`SparseLu::complete_partial`] consumes it. Between the two, other solves (which use their
/// own workspace) are harmless; completing a workspace that no `solve_partial` filled under the
/// factors and pattern in force panics instead of returning wrong numbers.
#[derive(Debug, Clone)]
pub struct PartialSolve<T> {
    pub(super) z: Vec<T>,
    /// The epoch of the `solve_partial` that filled it, until it is completed.
    pub(super) filled: Option<u64>,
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

impl<T: LuScalar> SparseLu<T> {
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
}

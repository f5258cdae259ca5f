//! The sparse complex bus admittance matrix with a fixed pattern.
//!
//! The pattern (every branch end pair plus every diagonal) is computed once; values are stamped
//! into known positions, so the dynamic simulator can add device admittances or change a branch
//! without touching the pattern, and a sparse factorization's symbolic part stays valid.

use num_complex::Complex64 as C64;

use super::Network;

/// Compressed-sparse-column complex matrix `Y` with `I = Y V`.
#[derive(Debug, Clone)]
pub struct YBus {
    n: usize,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    values: Vec<C64>,
    diag_pos: Vec<usize>,
    /// For each branch, the value positions of `(from,from), (from,to), (to,from), (to,to)`.
    branch_pos: Vec<[usize; 4]>,
}

impl YBus {
    /// Builds the pattern and the values from the network: branches, fixed shunts and the
    /// constant-admittance part of the loads.
    pub fn new(net: &Network) -> YBus {
        let n = net.n_buses();
        let mut cols: Vec<Vec<usize>> = (0..n).map(|i| vec![i]).collect();
        for br in &net.branches {
            cols[br.to].push(br.from);
            cols[br.from].push(br.to);
        }
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0);
        for c in &mut cols {
            c.sort_unstable();
            c.dedup();
            row_idx.extend_from_slice(c);
            col_ptr.push(row_idx.len());
        }
        let mut y = YBus {
            n,
            values: vec![C64::new(0.0, 0.0); row_idx.len()],
            diag_pos: Vec::new(),
            branch_pos: Vec::new(),
            col_ptr,
            row_idx,
        };
        y.diag_pos = (0..n)
            .map(|i| y.position(i, i).expect("diagonal is in the pattern"))
            .collect();
        y.branch_pos = net
            .branches
            .iter()
            .map(|br| {
                let p = |r, c| y.position(r, c).expect("branch entries are in the pattern");
                [
                    p(br.from, br.from),
                    p(br.from, br.to),
                    p(br.to, br.from),
                    p(br.to, br.to),
                ]
            })
            .collect();
        y.restamp(net);
        y
    }

    /// Recomputes all values from the network (pattern unchanged).
    pub fn restamp(&mut self, net: &Network) {
        self.values.iter_mut().for_each(|v| *v = C64::new(0.0, 0.0));
        for (br, pos) in net.branches.iter().zip(&self.branch_pos) {
            for k in 0..4 {
                self.values[pos[k]] += br.y[k];
            }
        }
        for (i, ysh) in net.bus_shunt_pu.iter().enumerate() {
            self.values[self.diag_pos[i]] += *ysh;
        }
        for l in &net.loads {
            // Drawn power S = conj(y) |V|^2, so the shunt admittance is conj of the P + jQ form.
            self.values[self.diag_pos[l.bus]] += l.y_pu.conj();
        }
    }

    /// Value position of entry `(row, col)`, if it is in the pattern.
    pub fn position(&self, row: usize, col: usize) -> Option<usize> {
        let (a, b) = (self.col_ptr[col], self.col_ptr[col + 1]);
        self.row_idx[a..b].binary_search(&row).ok().map(|p| a + p)
    }

    /// Adds `y` to the diagonal of bus `bus` (device Norton admittances, fault shunts).
    pub fn add_to_diagonal(&mut self, bus: usize, y: C64) {
        self.values[self.diag_pos[bus]] += y;
    }

    /// Value positions of branch `k`'s `(from,from), (from,to), (to,from), (to,to)` entries.
    pub fn branch_positions(&self, k: usize) -> [usize; 4] {
        self.branch_pos[k]
    }

    /// Dimension.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Column pointers (length n + 1).
    pub fn col_ptr(&self) -> &[usize] {
        &self.col_ptr
    }

    /// Row indices.
    pub fn row_idx(&self) -> &[usize] {
        &self.row_idx
    }

    /// Values.
    pub fn values(&self) -> &[C64] {
        &self.values
    }

    /// Position of each diagonal entry.
    pub fn diag_pos(&self) -> &[usize] {
        &self.diag_pos
    }

    /// Number of stored entries.
    pub fn nnz(&self) -> usize {
        self.row_idx.len()
    }

    /// `out = Y v`.
    pub fn mul(&self, v: &[C64], out: &mut [C64]) {
        assert_eq!(v.len(), self.n);
        assert_eq!(out.len(), self.n);
        out.iter_mut().for_each(|x| *x = C64::new(0.0, 0.0));
        for c in 0..self.n {
            let vc = v[c];
            for p in self.col_ptr[c]..self.col_ptr[c + 1] {
                out[self.row_idx[p]] += self.values[p] * vc;
            }
        }
    }
}

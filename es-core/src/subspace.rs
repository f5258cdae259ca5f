//! The guided-ES subspace: the last `k` surrogate gradients and an orthonormal basis `U` of
//! their span (thin QR, faer), used to draw perturbations with covariance
//! `alpha I + (1 - alpha) (n / k) U U^T`.

use faer::Mat;
use serde::{Deserialize, Serialize};

/// A FIFO of surrogate gradients and the basis of their span.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Subspace {
    n: usize,
    k_max: usize,
    /// Oldest first.
    gradients: Vec<Vec<f64>>,
    /// `U`, column-major `n x k`, `k = basis_k`.
    basis: Vec<f64>,
    basis_k: usize,
}

impl Subspace {
    /// An empty subspace of at most `k_max` directions in `n` dimensions.
    pub fn new(n: usize, k_max: usize) -> Subspace {
        Subspace {
            n,
            k_max,
            gradients: Vec::new(),
            basis: Vec::new(),
            basis_k: 0,
        }
    }

    /// Dimension of the basis now (0 until a non-zero gradient arrived).
    pub fn k(&self) -> usize {
        self.basis_k
    }

    /// The basis, column-major `n x k`.
    pub fn basis(&self) -> &[f64] {
        &self.basis
    }

    /// Adds a surrogate gradient (dropping the oldest beyond `k_max`) and recomputes the basis.
    /// Zero or non-finite gradients are ignored.
    pub fn push(&mut self, g: &[f64]) {
        assert_eq!(g.len(), self.n);
        if self.k_max == 0 || !g.iter().all(|x| x.is_finite()) || g.iter().all(|x| *x == 0.0) {
            return;
        }
        if self.gradients.len() == self.k_max {
            self.gradients.remove(0);
        }
        self.gradients.push(g.to_vec());
        self.rebuild();
    }

    fn rebuild(&mut self) {
        let k = self.gradients.len();
        let a = Mat::<f64>::from_fn(self.n, k, |i, j| self.gradients[j][i]);
        let qr = a.qr();
        let q = qr.compute_thin_Q();
        // Drop directions that the others already span (rank deficiency): R's diagonal tells.
        let r = qr.thin_R();
        let scale = (0..k).map(|j| r[(j, j)].abs()).fold(0.0, f64::max);
        let keep: Vec<usize> = (0..k)
            .filter(|&j| r[(j, j)].abs() > 1e-10 * scale)
            .collect();
        self.basis.clear();
        for &j in &keep {
            self.basis.extend((0..self.n).map(|i| q[(i, j)]));
        }
        self.basis_k = keep.len();
    }

    /// `out += scale * U c` for coefficients `c` (length `k()`).
    pub fn add_combination(&self, c: &[f64], scale: f64, out: &mut [f64]) {
        for (j, cj) in c.iter().enumerate().take(self.basis_k) {
            let col = &self.basis[j * self.n..(j + 1) * self.n];
            for (o, u) in out.iter_mut().zip(col) {
                *o += scale * cj * u;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn basis_is_orthonormal_and_spans_the_gradients() {
        let mut s = Subspace::new(5, 2);
        s.push(&[1.0, 1.0, 0.0, 0.0, 0.0]);
        s.push(&[1.0, 0.0, 1.0, 0.0, 0.0]);
        s.push(&[0.0, 0.0, 0.0, 2.0, 0.0]);
        assert_eq!(s.k(), 2, "FIFO of two");
        let u = s.basis();
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        assert!((dot(&u[..5], &u[..5]) - 1.0).abs() < 1e-12);
        assert!((dot(&u[5..], &u[5..]) - 1.0).abs() < 1e-12);
        assert!(dot(&u[..5], &u[5..]).abs() < 1e-12);
        // The newest gradient lies in the span: its projection is itself.
        let g = [0.0, 0.0, 0.0, 2.0, 0.0];
        let c = [dot(&u[..5], &g), dot(&u[5..], &g)];
        let mut p = [0.0; 5];
        s.add_combination(&c, 1.0, &mut p);
        for (a, b) in p.iter().zip(&g) {
            assert!((a - b).abs() < 1e-12);
        }
        // A repeated direction does not add a dimension.
        let mut t = Subspace::new(3, 3);
        t.push(&[1.0, 0.0, 0.0]);
        t.push(&[2.0, 0.0, 0.0]);
        assert_eq!(t.k(), 1);
        t.push(&[0.0; 3]);
        assert_eq!(t.k(), 1, "zero gradients are ignored");
    }
}

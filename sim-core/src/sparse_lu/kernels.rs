//! The triangular-solve kernels: flat update lists `z[target] -= value * z[source]` and the
//! final scaled scatter, in plain Rust for real scalars and with SSE2 for complex ones (the
//! only `unsafe` of the solver, tested bit for bit against the scalar arithmetic).

use faer::traits::ComplexField;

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

/// One entry of a triangular solve: `z[target] -= value * z[source]`.
#[doc(hidden)]
#[derive(Debug, Clone, Copy)]
pub struct Update<T> {
    pub(super) target: u32,
    pub(super) source: u32,
    pub(super) value: T,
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
}

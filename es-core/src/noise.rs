//! Seeded perturbations: the noise of direction `d` in iteration `t` of a job with seed `s` is
//! a pure function of `(s, t, d)`, rebuilt identically by any process, so no noise table or
//! noise vector ever travels.
//!
//! The generator is ChaCha8 (a counter-based stream cipher): the key comes from the job seed,
//! the 64-bit stream id is `(t << 24) | d` (up to 2^24 directions per iteration; a wider index
//! puts its bits above 24 into the key, [`stream_wide`]), and the Gaussians are `rand_distr`'s
//! ziggurat `StandardNormal`, portable and deterministic across platforms. Other uses of
//! randomness get their own domain (`Domain`) in the key, so a scenario sample can never repeat
//! a perturbation's stream.

use rand_chacha::ChaCha8Rng;
use rand_core::{RngCore, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

/// What a random stream is for; part of the key, so streams of different purposes never
/// coincide.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Domain {
    /// Parameter perturbations.
    Perturbation = 1,
    /// Scenario sampling (which training scenarios an iteration uses).
    Scenarios = 2,
    /// Latent search (MSO).
    Latent = 3,
    /// Initial parameters.
    Init = 4,
}

/// The maximum directions per iteration.
pub const MAX_DIRECTIONS: u32 = 1 << 24;

/// A generator for `(seed, domain, iteration, index)`.
pub fn stream(seed: u64, domain: Domain, iteration: u64, index: u32) -> ChaCha8Rng {
    assert!(index < MAX_DIRECTIONS, "direction index out of range");
    stream_wide(seed, domain, iteration, u64::from(index))
}

/// A generator for `(seed, domain, iteration, index)` with any 64-bit `index`: its low 24 bits
/// go into the stream id as [`stream`]'s index does, the rest into the key's last 8 bytes
/// (zero for an index below 2^24, so there it is [`stream`], bit for bit).
pub fn stream_wide(seed: u64, domain: Domain, iteration: u64, index: u64) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&(domain as u64).to_le_bytes());
    // A fixed tag makes the key recognizably ours.
    key[16..24].copy_from_slice(b"fidvr-es");
    key[24..].copy_from_slice(&(index >> 24).to_le_bytes());
    let mut rng = ChaCha8Rng::from_seed(key);
    rng.set_stream((iteration << 24) | (index & u64::from(MAX_DIRECTIONS - 1)));
    rng
}

/// Fills `out` with independent standard normal values of `(seed, domain, iteration, index)`.
pub fn fill_normal(seed: u64, domain: Domain, iteration: u64, index: u32, out: &mut [f64]) {
    let mut rng = stream(seed, domain, iteration, index);
    for x in out.iter_mut() {
        *x = StandardNormal.sample(&mut rng);
    }
}

/// [`fill_normal`] with a 64-bit index ([`stream_wide`]): the same values for an index below
/// 2^24.
pub fn fill_normal_wide(seed: u64, domain: Domain, iteration: u64, index: u64, out: &mut [f64]) {
    let mut rng = stream_wide(seed, domain, iteration, index);
    for x in out.iter_mut() {
        *x = StandardNormal.sample(&mut rng);
    }
}

/// The perturbation of `(seed, iteration, direction)` with covariance
/// `alpha I + (1 - alpha)(n / k) U U^T` for the column-major `n x k` orthonormal basis `U`
/// (`k = 0`: isotropic). What a worker calls with the basis published for the iteration; the
/// optimizer calls it too, so both compute the same bits.
pub fn perturbation_in_basis(
    seed: u64,
    iteration: u64,
    direction: u32,
    basis: &[f64],
    k: usize,
    alpha: f64,
    out: &mut [f64],
) {
    let n = out.len();
    if k == 0 {
        fill_normal(seed, Domain::Perturbation, iteration, direction, out);
        return;
    }
    debug_assert_eq!(basis.len(), n * k);
    let mut draw = vec![0.0; n + k];
    fill_normal(seed, Domain::Perturbation, iteration, direction, &mut draw);
    let a = alpha.sqrt();
    for (o, d) in out.iter_mut().zip(&draw[..n]) {
        *o = a * d;
    }
    let c = ((1.0 - alpha) * n as f64 / k as f64).sqrt();
    for (j, cj) in draw[n..].iter().enumerate() {
        let col = &basis[j * n..(j + 1) * n];
        for (o, u) in out.iter_mut().zip(col) {
            *o += c * cj * u;
        }
    }
}

/// A uniform integer below `n` from a stream (for scenario sampling).
pub fn below(rng: &mut ChaCha8Rng, n: u64) -> u64 {
    assert!(n > 0);
    // Rejection sampling: unbiased.
    let zone = u64::MAX - (u64::MAX % n);
    loop {
        let x = rng.next_u64();
        if x < zone {
            return x % n;
        }
    }
}

/// A uniform value in `[0, 1)`.
pub fn unit(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_key_gives_the_same_bits_and_others_differ() {
        let mut a = vec![0.0; 1000];
        let mut b = vec![0.0; 1000];
        fill_normal(7, Domain::Perturbation, 3, 5, &mut a);
        fill_normal(7, Domain::Perturbation, 3, 5, &mut b);
        assert_eq!(a, b);
        for (s, d, t, i) in [
            (8, Domain::Perturbation, 3, 5),
            (7, Domain::Scenarios, 3, 5),
            (7, Domain::Perturbation, 4, 5),
            (7, Domain::Perturbation, 3, 6),
        ] {
            fill_normal(s, d, t, i, &mut b);
            assert_ne!(a, b, "{s} {d:?} {t} {i}");
        }
        // A prefix of a longer draw is the shorter draw.
        let mut c = vec![0.0; 10];
        fill_normal(7, Domain::Perturbation, 3, 5, &mut c);
        assert_eq!(c[..], a[..10]);
    }

    #[test]
    fn a_wide_index_below_2_24_is_the_narrow_one_and_above_it_is_another_stream() {
        let mut a = vec![0.0; 64];
        let mut b = vec![0.0; 64];
        for (t, i) in [(0, 0), (3, 5), (1023, (1 << 24) - 1), (7, 4095)] {
            fill_normal(9, Domain::Latent, t, i, &mut a);
            fill_normal_wide(9, Domain::Latent, t, u64::from(i), &mut b);
            assert_eq!(a, b, "{t} {i}");
        }
        // Indices that agree in their low 24 bits, or whose stream ids would collide with
        // another iteration's, are different streams.
        let mut seen: Vec<Vec<f64>> = Vec::new();
        for (t, i) in [
            (0, 0),
            (0, 1 << 24),
            (1, 0),
            (0, 1 << 40),
            (0, u64::MAX),
            (0, (1 << 24) - 1 + (1 << 24)),
        ] {
            fill_normal_wide(9, Domain::Latent, t, i, &mut b);
            assert!(!seen.contains(&b), "{t} {i}");
            seen.push(b.clone());
        }
    }

    #[test]
    fn draws_are_standard_normal() {
        let mut a = vec![0.0; 200_000];
        fill_normal(1, Domain::Perturbation, 0, 0, &mut a);
        let n = a.len() as f64;
        let mean = a.iter().sum::<f64>() / n;
        let var = a.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        // 4.5 standard errors.
        assert!(mean.abs() < 4.5 / n.sqrt(), "{mean}");
        assert!((var - 1.0).abs() < 4.5 * (2.0 / n).sqrt(), "{var}");
    }

    #[test]
    fn the_first_values_are_pinned() {
        // Guards against a dependency update changing the streams (checkpoints and
        // distributed runs depend on them).
        let mut a = [0.0; 3];
        fill_normal(42, Domain::Perturbation, 0, 0, &mut a);
        assert_eq!(
            a.map(f64::to_bits),
            [
                13834387483650432280,
                13828185506335884106,
                13826110365100670841
            ],
            "{a:?}: -1.8511031869582606, -0.7369937921977023, -0.5066068343294169 expected"
        );
        assert!(a.iter().all(|x| x.is_finite() && x.abs() < 6.0));
    }
}

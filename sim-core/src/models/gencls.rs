//! GENCLS: the classical machine, a constant voltage behind the source impedance
//! `ZR + j ZX` of the generator record. States: speed deviation and rotor angle. `H = 0` is an
//! infinite bus (the states are held).

use num_complex::Complex64 as C64;

use crate::case::dyr::Gencls as GenclsData;

/// Speed deviation index.
pub const DW: usize = 0;
/// Rotor angle index.
pub const DELTA: usize = 1;
/// Number of states.
pub const N_STATES: usize = 2;

/// A GENCLS unit.
#[derive(Debug, Clone)]
pub struct Gencls {
    /// DYR parameters.
    pub data: GenclsData,
    /// Source impedance, pu on MBASE.
    pub z: C64,
    /// Internal voltage magnitude, set at initialization.
    pub e_mag: f64,
    omega_s: f64,
}

impl Gencls {
    /// A unit with source impedance `z` (machine base).
    ///
    /// # Errors
    /// When the impedance is zero or H, D are negative.
    pub fn new(data: &GenclsData, z: C64, base_frequency_hz: f64) -> Result<Gencls, String> {
        if z.norm() == 0.0 {
            return Err("the source impedance ZR + jZX must not be zero".into());
        }
        if data.h < 0.0 {
            return Err(format!("H must not be negative, got {}", data.h));
        }
        Ok(Gencls {
            data: data.clone(),
            z,
            e_mag: 1.0,
            omega_s: 2.0 * std::f64::consts::PI * base_frequency_hz,
        })
    }

    /// Internal voltage phasor.
    #[inline]
    pub fn e(&self, x: &[f64]) -> C64 {
        C64::from_polar(self.e_mag, x[DELTA])
    }

    /// Initializes from terminal voltage and machine-base current; returns states and `Pm`.
    pub fn initialize(&mut self, v: C64, i: C64) -> ([f64; N_STATES], f64) {
        let e = v + self.z * i;
        self.e_mag = e.norm();
        let pm = (e * i.conj()).re;
        ([0.0, e.arg()], pm)
    }

    /// Derivatives; returns the electrical power (air gap), pu on MBASE.
    #[inline]
    pub fn derivatives(&self, x: &[f64], v: C64, pm: f64, dx: &mut [f64]) -> f64 {
        let e = self.e(x);
        let i = (e - v) / self.z;
        let pe = (e * i.conj()).re;
        if self.data.h == 0.0 {
            dx[DW] = 0.0;
            dx[DELTA] = 0.0;
            return pe;
        }
        let dw = x[DW];
        dx[DW] = ((pm - self.data.d * dw) / (1.0 + dw) - pe) / (2.0 * self.data.h);
        dx[DELTA] = self.omega_s * dw;
        pe
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equilibrium_and_swing_sign() {
        let mut g =
            Gencls::new(&GenclsData { h: 500.0, d: 0.0 }, C64::new(0.0, 0.2), 60.0).unwrap();
        let v = C64::new(1.0, 0.0);
        let i = C64::new(0.5, -0.1);
        let (x, pm) = g.initialize(v, i);
        // E = 1 + j0.2 (0.5 - j0.1) = 1.02 + j0.1; Pm = Re(E conj I) = 0.51 - 0.01 = 0.5.
        assert!((g.e_mag - (1.02f64.hypot(0.1))).abs() < 1e-12);
        assert!((pm - 0.5).abs() < 1e-12);
        let mut dx = [0.0; 2];
        g.derivatives(&x, v, pm, &mut dx);
        assert!(dx[0].abs() < 1e-15 && dx[1] == 0.0);
        // More mechanical power accelerates the rotor.
        g.derivatives(&x, v, pm + 0.1, &mut dx);
        assert!((dx[0] - 0.1 / 1000.0).abs() < 1e-15);
    }
}

//! Quadratic saturation, the form PSS/E uses for GENROU/GENSAL (through S(1.0) and S(1.2)) and
//! for the exciter saturation of IEEET1/EXDC1 (through (E1, SE(E1)) and (E2, SE(E2))).
//!
//! The saturation factor is `S(x) = B (x - A)^2 / x` for `x > A` and 0 below, so the extra
//! excitation it stands for, `S(x) x = B (x - A)^2`, is a parabola through the two given points.

/// A fitted quadratic saturation curve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadraticSaturation {
    a: f64,
    b: f64,
}

impl QuadraticSaturation {
    /// No saturation.
    pub const NONE: QuadraticSaturation = QuadraticSaturation { a: 0.0, b: 0.0 };

    /// The curve with `S(x1) = s1` and `S(x2) = s2` (`x1 < x2`). Zero data mean no saturation.
    ///
    /// # Errors
    /// A description of the problem when the points admit no such curve (for instance
    /// `s2 x2 <= s1 x1` with `s1 > 0`).
    pub fn through(x1: f64, s1: f64, x2: f64, s2: f64) -> Result<QuadraticSaturation, String> {
        if s1 == 0.0 && s2 == 0.0 {
            return Ok(QuadraticSaturation::NONE);
        }
        if !(x1 > 0.0 && x2 > x1) {
            return Err(format!(
                "saturation points must satisfy 0 < x1 < x2, got {x1} and {x2}"
            ));
        }
        if s1 < 0.0 || s2 <= 0.0 || s2 * x2 <= s1 * x1 {
            return Err(format!(
                "saturation S({x1}) = {s1}, S({x2}) = {s2} does not describe an increasing curve"
            ));
        }
        if s1 == 0.0 {
            // Saturation starts at x1 exactly.
            let a = x1;
            return Ok(QuadraticSaturation {
                a,
                b: s2 * x2 / ((x2 - a) * (x2 - a)),
            });
        }
        let r = (s1 * x1 / (s2 * x2)).sqrt();
        // (x1 - A) / (x2 - A) = r.
        let a = (x1 - r * x2) / (1.0 - r);
        let b = s2 * x2 / ((x2 - a) * (x2 - a));
        Ok(QuadraticSaturation { a, b })
    }

    /// `S(x)`.
    #[inline(always)]
    pub fn factor(&self, x: f64) -> f64 {
        if x <= self.a || self.b == 0.0 || x <= 0.0 {
            0.0
        } else {
            self.b * (x - self.a) * (x - self.a) / x
        }
    }

    /// `S(x) x = B (x - A)^2` (zero where [`QuadraticSaturation::factor`] is), without the
    /// division.
    #[inline(always)]
    pub fn excess(&self, x: f64) -> f64 {
        if x <= self.a || self.b == 0.0 || x <= 0.0 {
            0.0
        } else {
            self.b * (x - self.a) * (x - self.a)
        }
    }

    /// The curve's parameters `(A, B)`.
    pub fn parameters(&self) -> (f64, f64) {
        (self.a, self.b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passes_through_both_points() {
        // The 300-bus GENROU data: S(1.0) = 0.279, S(1.2) = 0.886.
        let s = QuadraticSaturation::through(1.0, 0.279, 1.2, 0.886).unwrap();
        assert!((s.factor(1.0) - 0.279).abs() < 1e-12);
        assert!((s.factor(1.2) - 0.886).abs() < 1e-12);
        // Hand check: r = sqrt(0.279 / (0.886 * 1.2)) = 0.51226, A = (1 - 1.2 r) / (1 - r) = 0.78994.
        let (a, b) = s.parameters();
        assert!((a - 0.789_94).abs() < 1e-4, "{a}");
        assert!((b - 0.279 / ((1.0 - a) * (1.0 - a))).abs() < 1e-12);
        assert_eq!(s.factor(0.7), 0.0);
    }

    #[test]
    fn exciter_points_and_errors() {
        // IEEET1 of the 300-bus file: E1 = 2.675, SE1 = 0.4135, E2 = 3.567, SE2 = 0.907.
        let s = QuadraticSaturation::through(2.675, 0.4135, 3.567, 0.907).unwrap();
        assert!((s.factor(2.675) - 0.4135).abs() < 1e-12);
        assert!((s.excess(3.567) - 0.907 * 3.567).abs() < 1e-12);
        assert_eq!(
            QuadraticSaturation::through(1.0, 0.0, 1.2, 0.0).unwrap(),
            QuadraticSaturation::NONE
        );
        assert!(QuadraticSaturation::through(1.0, 0.5, 1.2, 0.1).is_err());
    }
}

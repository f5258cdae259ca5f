//! Action masks: physics knowledge that vetoes shedding where the voltage already meets the
//! recovery criterion (the paper's section IV).
//!
//! A mask is 0 or 1 per action bus and multiplies the **shed amount**: an action `a` in
//! `[-1, 1]` asks to shed `max_shed * (1 - a) / 2`, and the masked action is
//! `1 - mask * (1 - a)`, so a masked bus sheds nothing. (The paper writes "action times mask";
//! on the `[-1, 1]` scale that would turn a masked action into 0, which sheds half the maximum:
//! 10 % of the bus's load. We read the paper as meaning the shedding is masked.)
//!
//! The criterion is the voltage envelope after clearing: a bus may shed while its voltage is
//! below `Vth1` until `t1` after clearing, below `Vth2` until `t2`, and below `Vth3` after; never
//! before clearing. The fixed mask uses 0.8 / 0.9 / 0.95 pu with 0.33 / 0.5 s (the reference
//! environment's fixed mask); the trainable mask takes the five values from the policy's own
//! outputs at every step (eq. 13 to 15), bounded by [`crate::policy::CRITERION_BOUNDS`].

use serde::{Deserialize, Serialize};

/// Which mask.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaskKind {
    /// No mask.
    None,
    /// The fixed criterion.
    Fixed,
    /// The policy's own criterion.
    Trainable,
}

/// The fixed criterion `[Vth1, Vth2, Vth3, t1, t2]`.
pub const FIXED_CRITERION: [f64; 5] = [0.8, 0.9, 0.95, 0.33, 0.5];

/// The voltage threshold of a criterion `dt` seconds after clearing (`None` before clearing:
/// no shedding).
pub fn threshold(criterion: &[f64], dt: f64) -> Option<f64> {
    let [v1, v2, v3, t1, t2] = [
        criterion[0],
        criterion[1],
        criterion[2],
        criterion[3],
        criterion[4],
    ];
    if dt < 0.0 {
        None
    } else if dt < t1 {
        Some(v1)
    } else if dt < t2 {
        Some(v2)
    } else {
        Some(v3)
    }
}

/// Applies a mask in place. `voltages[j]` is the voltage of action bus `j`, `dt` the time of
/// the action after clearing (negative before), `criterion` the policy's five outputs (used by
/// [`MaskKind::Trainable`]). Returns the number of masked buses.
pub fn apply(
    kind: MaskKind,
    criterion: &[f64],
    voltages: &[f64],
    dt: f64,
    actions: &mut [f64],
) -> usize {
    let c: &[f64] = match kind {
        MaskKind::None => return 0,
        MaskKind::Fixed => &FIXED_CRITERION,
        MaskKind::Trainable => criterion,
    };
    let level = threshold(c, dt);
    let mut masked = 0;
    for (a, v) in actions.iter_mut().zip(voltages) {
        let allowed = level.is_some_and(|l| *v < l);
        if !allowed {
            *a = 1.0;
            masked += 1;
        }
    }
    masked
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_mask_by_the_envelope() {
        let v = [0.75, 0.85, 0.93, 0.97];
        let mut a = [-1.0; 4];
        // Before clearing: nothing sheds.
        assert_eq!(apply(MaskKind::Fixed, &[], &v, -0.1, &mut a), 4);
        assert_eq!(a, [1.0; 4]);
        // 0.1 s after: below 0.8 only.
        let mut a = [-1.0; 4];
        apply(MaskKind::Fixed, &[], &v, 0.1, &mut a);
        assert_eq!(a, [-1.0, 1.0, 1.0, 1.0]);
        // 0.4 s: below 0.9.
        let mut a = [-0.5; 4];
        apply(MaskKind::Fixed, &[], &v, 0.4, &mut a);
        assert_eq!(a, [-0.5, -0.5, 1.0, 1.0]);
        // 2 s: below 0.95.
        let mut a = [0.0; 4];
        apply(MaskKind::Fixed, &[], &v, 2.0, &mut a);
        assert_eq!(a, [0.0, 0.0, 0.0, 1.0]);
        // No mask changes nothing.
        let mut a = [0.3; 4];
        assert_eq!(apply(MaskKind::None, &[], &v, -1.0, &mut a), 0);
        assert_eq!(a, [0.3; 4]);
    }

    #[test]
    fn trainable_mask_uses_the_policy_criterion() {
        let c = [0.7, 0.86, 0.93, 0.25, 0.45];
        let v = [0.72, 0.8, 0.9];
        let mut a = [-1.0; 3];
        apply(MaskKind::Trainable, &c, &v, 0.2, &mut a);
        assert_eq!(a, [1.0, 1.0, 1.0], "0.2 s: below 0.70 only");
        let mut a = [-1.0; 3];
        apply(MaskKind::Trainable, &c, &v, 0.3, &mut a);
        assert_eq!(a, [-1.0, -1.0, 1.0], "0.3 s: below 0.86");
        let mut a = [-1.0; 3];
        apply(MaskKind::Trainable, &c, &v, 0.5, &mut a);
        assert_eq!(a, [-1.0, -1.0, -1.0], "0.5 s: below 0.93");
    }
}

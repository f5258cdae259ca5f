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
//! below `Vth1` up to `t1` after clearing, below `Vth2` up to `t2`, and below `Vth3` after (the
//! windows `(0, t1]`, `(t1, t2]`, `(t2, ...)` of the reference). Never before clearing, and not
//! at the clearing time itself: a fault that clears on a control step's boundary (the training
//! faults, at 1.1 s) is still on in the observation taken then
//! ([`sim_core::env::observed_after_clearing`]), and a mask that let that snapshot through
//! would shed on the faulted grid's voltages. The fixed mask is the reference environment's
//! (HADREC's GridPACK environment): 0.8 / 0.9 / 0.95 pu with 0.33 / 0.5 s, and no shedding at
//! all in the first [`FIXED_HOLD_OFF_S`] after clearing. The trainable mask takes the five
//! values from the policy's own outputs at every step (eq. 13 to 15), bounded by
//! [`crate::policy::CRITERION_BOUNDS`]; the paper gives it no hold-off.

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

/// The fixed mask sheds nothing in this long after clearing (the reference's mask: "always
/// before T_c + 0.15 s").
pub const FIXED_HOLD_OFF_S: f64 = 0.15;

/// The voltage threshold of a criterion `dt` seconds after clearing (`None` until the cleared
/// grid is observed: no shedding).
pub fn threshold(criterion: &[f64], dt: f64) -> Option<f64> {
    let [v1, v2, v3, t1, t2] = [
        criterion[0],
        criterion[1],
        criterion[2],
        criterion[3],
        criterion[4],
    ];
    // Times within the simulator's tolerance of a window's end belong to that window, so the
    // windows are right-closed however the clock's last bits fall.
    let tol = sim_core::env::EVENT_TIME_TOLERANCE_S;
    if !sim_core::env::observed_after_clearing(dt) {
        None
    } else if dt <= t1 + tol {
        Some(v1)
    } else if dt <= t2 + tol {
        Some(v2)
    } else {
        Some(v3)
    }
}

/// The voltage below which a bus may shed under mask `kind`, `dt` seconds after clearing, with
/// the policy's criterion outputs `criterion` (used by [`MaskKind::Trainable`]); `None`: no bus
/// may shed (before clearing, in the fixed mask's hold-off, and always without a mask, which
/// does not filter).
pub fn level(kind: MaskKind, criterion: &[f64], dt: f64) -> Option<f64> {
    match kind {
        MaskKind::None => None,
        MaskKind::Fixed if dt < FIXED_HOLD_OFF_S - sim_core::env::EVENT_TIME_TOLERANCE_S => None,
        MaskKind::Fixed => threshold(&FIXED_CRITERION, dt),
        MaskKind::Trainable => threshold(criterion, dt),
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
    if kind == MaskKind::None {
        return 0;
    }
    let level = level(kind, criterion, dt);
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
        // At the clearing time (the faulted snapshot) and in the hold-off: nothing.
        for dt in [0.0, 1e-12, 0.1, 0.149] {
            let mut a = [-1.0; 4];
            assert_eq!(apply(MaskKind::Fixed, &[], &v, dt, &mut a), 4, "{dt}");
        }
        // 0.2 s after: below 0.8 only.
        let mut a = [-1.0; 4];
        apply(MaskKind::Fixed, &[], &v, 0.2, &mut a);
        assert_eq!(a, [-1.0, 1.0, 1.0, 1.0]);
        // The windows are right-closed: at 0.33 s still 0.8, at 0.5 s still 0.9 (a clock a few
        // ulps past the boundary too).
        let mut a = [-1.0; 4];
        apply(MaskKind::Fixed, &[], &v, 0.33, &mut a);
        assert_eq!(a, [-1.0, 1.0, 1.0, 1.0]);
        let mut a = [-1.0; 4];
        apply(MaskKind::Fixed, &[], &v, 0.5 + 4.0 * f64::EPSILON, &mut a);
        assert_eq!(a, [-1.0, -1.0, 1.0, 1.0]);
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
        // No hold-off, but not at the clearing time itself.
        let mut a = [-1.0; 3];
        assert_eq!(apply(MaskKind::Trainable, &c, &[0.5; 3], 0.0, &mut a), 3);
        let mut a = [-1.0; 3];
        apply(MaskKind::Trainable, &c, &[0.5, 0.72, 0.8], 0.1, &mut a);
        assert_eq!(a, [-1.0, 1.0, 1.0], "0.1 s: below 0.70 only");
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

//! Wheel limits (`[controller.limits]`, docs/src/model.md "Wheel limits"): what a law's
//! command may ask of the wheels, applied between the law and the wire so every law
//! gets them, and what was applied given back to the law so its adaptation learns
//! from the command the wheels were sent, not the one it computed.
//!
//! Sans-IO: the time since the previous command comes in with each command.

use kinematics::WheelSpeeds;

/// How a command beyond the speed limit is brought within it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Saturation {
    /// Each wheel on its own (what a plant's drives do): the commanded curvature changes.
    Clip,
    /// Both wheels by one factor, so the curvature ω/v of the command is kept.
    Scale,
}

/// What an adaptive law learns from while a command is limited.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Adaptation {
    /// From the command as applied (the body speeds the limited wheel speeds stand for).
    Applied,
    /// Conditional integration: no update in a step whose command was limited.
    Conditional,
}

/// The checked `[controller.limits]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelLimits {
    /// Largest |wheel speed| [rad/s] (> 0).
    pub wheel_speed_limit_rad_s: f64,
    /// Largest change of a wheel's speed per second [rad/s²]; infinite for none.
    pub wheel_accel_limit_rad_s2: f64,
    pub saturation: Saturation,
    pub adaptation: Adaptation,
}

/// One command through the limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limited {
    /// The command the law computed.
    pub unlimited: WheelSpeeds,
    /// The command to send: within both limits.
    pub wheels: WheelSpeeds,
    /// The largest |wheel speed| sent over the largest computed: 1 when the command
    /// was not limited (or was zero), below 1 when cut; above 1 when the acceleration
    /// limit keeps a wheel faster than computed (ramping down).
    pub factor: f64,
}

impl Limited {
    /// The command as it was computed, nothing limited.
    pub fn unchanged(wheels: WheelSpeeds) -> Self {
        Self { unlimited: wheels, wheels, factor: 1.0 }
    }

    /// Whether the limits changed the command.
    pub fn is_limited(&self) -> bool {
        self.wheels != self.unlimited
    }
}

/// The body speeds (v, ω) a limited command stands for, in the law's own terms: eq.
/// (14) ω1 = β̂1 v + β̂2 ω, ω2 = β̂1 v − β̂2 ω inverted with the estimates `beta_hat`
/// the wheels were computed with. An unlimited command gives back (v, ω) as computed;
/// a component whose estimate is zero (the wheels carry none of it) is scaled by the
/// limit's factor.
pub fn applied_twist(v_m_s: f64, omega_rad_s: f64, beta_hat: [f64; 2], limited: &Limited) -> (f64, f64) {
    if !limited.is_limited() {
        return (v_m_s, omega_rad_s);
    }
    let (r, l) = (limited.wheels.right_rad_s, limited.wheels.left_rad_s);
    let invert = |sum: f64, b: f64, computed: f64| match b.abs() > 1e-9 {
        true => sum / (2.0 * b),
        false => limited.factor * computed,
    };
    (invert(r + l, beta_hat[0], v_m_s), invert(r - l, beta_hat[1], omega_rad_s))
}

fn peak(w: WheelSpeeds) -> f64 {
    w.right_rad_s.abs().max(w.left_rad_s.abs())
}

/// Applies [`WheelLimits`] to a stream of commands; remembers the last command sent
/// (the acceleration limit's starting point: zero, a robot at rest, at first).
#[derive(Debug, Clone, PartialEq)]
pub struct Limiter {
    limits: WheelLimits,
    previous: WheelSpeeds,
}

impl Limiter {
    pub fn new(limits: WheelLimits) -> Self {
        Self { limits, previous: WheelSpeeds::ZERO }
    }

    pub fn limits(&self) -> &WheelLimits {
        &self.limits
    }

    /// Back to a robot at rest (a new run, a restarted plant).
    pub fn reset(&mut self) {
        self.previous = WheelSpeeds::ZERO;
    }

    /// The command to send for `wanted`, `dt_s` after the previous one. A non-finite
    /// command is passed through unchanged (the loops never send it).
    ///
    /// First the speed limit (clip or scale, [`Saturation`]), then the acceleration
    /// limit on the change from the previous command sent: under `clip` each wheel's
    /// change is clipped to a·dt, under `scale` the change of both by one factor (its
    /// direction kept). The result lies between the previous command and the
    /// speed-limited one, so it is within the speed limit too.
    pub fn apply(&mut self, wanted: WheelSpeeds, dt_s: f64) -> Limited {
        if !wanted.is_finite() {
            return Limited::unchanged(wanted);
        }
        let l = &self.limits;
        let lim = l.wheel_speed_limit_rad_s;
        let mut w = match l.saturation {
            Saturation::Clip => WheelSpeeds {
                right_rad_s: wanted.right_rad_s.clamp(-lim, lim),
                left_rad_s: wanted.left_rad_s.clamp(-lim, lim),
            },
            Saturation::Scale if peak(wanted) > lim => {
                let k = lim / peak(wanted);
                WheelSpeeds { right_rad_s: k * wanted.right_rad_s, left_rad_s: k * wanted.left_rad_s }
            }
            Saturation::Scale => wanted,
        };
        let step = l.wheel_accel_limit_rad_s2 * dt_s.max(0.0);
        if step.is_finite() {
            let p = self.previous;
            let (dr, dl) = (w.right_rad_s - p.right_rad_s, w.left_rad_s - p.left_rad_s);
            w = match l.saturation {
                Saturation::Clip => WheelSpeeds {
                    right_rad_s: p.right_rad_s + dr.clamp(-step, step),
                    left_rad_s: p.left_rad_s + dl.clamp(-step, step),
                },
                Saturation::Scale if dr.abs().max(dl.abs()) > step => {
                    let k = step / dr.abs().max(dl.abs());
                    WheelSpeeds { right_rad_s: p.right_rad_s + k * dr, left_rad_s: p.left_rad_s + k * dl }
                }
                Saturation::Scale => w,
            };
        }
        // k·w can round a last bit past the limit.
        let w = WheelSpeeds { right_rad_s: w.right_rad_s.clamp(-lim, lim), left_rad_s: w.left_rad_s.clamp(-lim, lim) };
        self.previous = w;
        let factor = if w == wanted || peak(wanted) == 0.0 { 1.0 } else { peak(w) / peak(wanted) };
        Limited { unlimited: wanted, wheels: w, factor }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn limits(saturation: Saturation, accel: f64) -> WheelLimits {
        WheelLimits {
            wheel_speed_limit_rad_s: 30.0,
            wheel_accel_limit_rad_s2: accel,
            saturation,
            adaptation: Adaptation::Applied,
        }
    }

    fn w(right_rad_s: f64, left_rad_s: f64) -> WheelSpeeds {
        WheelSpeeds { right_rad_s, left_rad_s }
    }

    #[test]
    fn clip_limits_each_wheel_and_scale_both_by_one_factor() {
        let wanted = w(60.0, 15.0);
        let clipped = Limiter::new(limits(Saturation::Clip, f64::INFINITY)).apply(wanted, 0.001);
        assert_eq!(clipped.wheels, w(30.0, 15.0));
        assert_eq!(clipped.factor, 0.5);
        let scaled = Limiter::new(limits(Saturation::Scale, f64::INFINITY)).apply(wanted, 0.001);
        assert_eq!(scaled.wheels, w(30.0, 7.5));
        assert_eq!(scaled.factor, 0.5);
        assert!(scaled.is_limited() && clipped.is_limited());
        let inside = Limiter::new(limits(Saturation::Scale, f64::INFINITY)).apply(w(-29.0, 3.0), 0.001);
        assert_eq!(inside, Limited::unchanged(w(-29.0, 3.0)));
    }

    #[test]
    fn the_acceleration_limit_ramps_from_rest() {
        let mut l = Limiter::new(limits(Saturation::Clip, 1000.0));
        let first = l.apply(w(20.0, -5.0), 0.01);
        assert_eq!(first.wheels, w(10.0, -5.0), "10 rad/s in 10 ms at 1000 rad/s²");
        let second = l.apply(w(20.0, -5.0), 0.01);
        assert_eq!(second.wheels, w(20.0, -5.0));
        let mut s = Limiter::new(limits(Saturation::Scale, 1000.0));
        assert_eq!(s.apply(w(20.0, -5.0), 0.01).wheels, w(10.0, -2.5), "the change scaled as one");
        s.reset();
        assert_eq!(s.apply(w(4.0, 2.0), 0.01).wheels, w(4.0, 2.0));
    }

    fn arb_wheel() -> impl Strategy<Value = f64> {
        prop_oneof![-1e4..1e4f64, -40.0..40.0f64, Just(0.0)]
    }

    proptest! {
        /// The command sent never exceeds either limit, whatever came before it.
        #[test]
        fn the_command_sent_is_within_the_limits(
            seq in prop::collection::vec((arb_wheel(), arb_wheel(), 1e-4..0.1f64), 1..40),
            scale in any::<bool>(),
            accel in prop_oneof![Just(f64::INFINITY), 10.0..1e5f64],
        ) {
            let sat = if scale { Saturation::Scale } else { Saturation::Clip };
            let mut l = Limiter::new(limits(sat, accel));
            let mut prev = WheelSpeeds::ZERO;
            for (r, le, dt) in seq {
                let out = l.apply(w(r, le), dt);
                prop_assert!(peak(out.wheels) <= 30.0, "{out:?}");
                if accel.is_finite() {
                    let tol = 1e-9 * (1.0 + accel * dt);
                    prop_assert!((out.wheels.right_rad_s - prev.right_rad_s).abs() <= accel * dt + tol, "{out:?}");
                    prop_assert!((out.wheels.left_rad_s - prev.left_rad_s).abs() <= accel * dt + tol, "{out:?}");
                }
                prop_assert!(out.factor > 0.0 || peak(out.wheels) == 0.0);
                // Past 1 only when the acceleration limit holds a wheel faster than computed.
                prop_assert!(out.factor <= 1.0 || accel.is_finite(), "{out:?}");
                prev = out.wheels;
            }
        }

        /// `scale` keeps the curvature: ω/v of the sent command, in the law's own
        /// terms (eq. (14) inverted with any β̂), equals the computed one's.
        #[test]
        fn scale_keeps_the_curvature(
            v in 0.5..50.0f64, reverse in any::<bool>(), omega in -20.0..20.0f64,
            b1 in 1.0..20.0f64, b2 in 0.5..20.0f64,
        ) {
            // β̂ within the paper robot's range and beyond (β1 = 1/r, β2 = R/r).
            let v = if reverse { -v } else { v };
            let wanted = w(b1 * v + b2 * omega, b1 * v - b2 * omega);
            let out = Limiter::new(limits(Saturation::Scale, f64::INFINITY)).apply(wanted, 0.001);
            let (r, le) = (out.wheels.right_rad_s, out.wheels.left_rad_s);
            let (v_sent, omega_sent) = ((r + le) / (2.0 * b1), (r - le) / (2.0 * b2));
            let curvature = omega / v;
            prop_assert!((omega_sent / v_sent - curvature).abs() <= 1e-12 * curvature.abs().max(1.0),
                "ω/v {} sent, {} computed", omega_sent / v_sent, curvature);
        }
    }
}

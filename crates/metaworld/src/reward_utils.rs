//! Port of `metaworld/utils/reward_utils.py` (itself from dm_control): the shaped-reward
//! building blocks every v3 task's `compute_reward` uses.
//!
//! The arithmetic follows the Python expressions operation for operation, so the results
//! agree with the reference to the last bit or so; the unit tests pin them to values the
//! Python reference computed.

/// The value [`tolerance`] returns at `margin` distance outside `bounds`
/// (Python `_DEFAULT_VALUE_AT_MARGIN`).
pub const DEFAULT_VALUE_AT_MARGIN: f64 = 0.1;

/// The sigmoid shapes of `reward_utils._sigmoids`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sigmoid {
    Gaussian,
    Hyperbolic,
    LongTail,
    Reciprocal,
    Cosine,
    Linear,
    Quadratic,
    TanhSquared,
}

/// Python `_sigmoids(x, value_at_1, sigmoid)`: maps `x >= 0` to (0, 1], 1 at `x == 0` and
/// `value_at_1` at `x == 1`.
///
/// # Panics
/// If `value_at_1` is outside the range Python accepts (its `ValueError`): `[0, 1)` for
/// cosine, linear and quadratic, `(0, 1)` otherwise. Task code passes constants, so this is
/// a programming error, not a runtime condition.
pub fn sigmoids(x: f64, value_at_1: f64, sigmoid: Sigmoid) -> f64 {
    match sigmoid {
        Sigmoid::Cosine | Sigmoid::Linear | Sigmoid::Quadratic => assert!(
            (0.0..1.0).contains(&value_at_1),
            "`value_at_1` must be nonnegative and smaller than 1, got {value_at_1}"
        ),
        _ => assert!(
            0.0 < value_at_1 && value_at_1 < 1.0,
            "`value_at_1` must be strictly between 0 and 1, got {value_at_1}"
        ),
    }
    match sigmoid {
        Sigmoid::Gaussian => {
            let scale = (-2.0 * value_at_1.ln()).sqrt();
            let t = x * scale;
            (-0.5 * (t * t)).exp()
        }
        Sigmoid::Hyperbolic => {
            let scale = (1.0 / value_at_1).acosh();
            1.0 / (x * scale).cosh()
        }
        Sigmoid::LongTail => {
            let scale = (1.0 / value_at_1 - 1.0).sqrt();
            let t = x * scale;
            1.0 / (t * t + 1.0)
        }
        Sigmoid::Reciprocal => {
            let scale = 1.0 / value_at_1 - 1.0;
            1.0 / (x.abs() * scale + 1.0)
        }
        Sigmoid::Cosine => {
            let scale = (2.0 * value_at_1 - 1.0).acos() / std::f64::consts::PI;
            let scaled_x = x * scale;
            if scaled_x.abs() < 1.0 {
                (1.0 + (std::f64::consts::PI * scaled_x).cos()) / 2.0
            } else {
                0.0
            }
        }
        Sigmoid::Linear => {
            let scale = 1.0 - value_at_1;
            let scaled_x = x * scale;
            if scaled_x.abs() < 1.0 {
                1.0 - scaled_x
            } else {
                0.0
            }
        }
        Sigmoid::Quadratic => {
            let scale = (1.0 - value_at_1).sqrt();
            let scaled_x = x * scale;
            if scaled_x.abs() < 1.0 {
                1.0 - scaled_x * scaled_x
            } else {
                0.0
            }
        }
        Sigmoid::TanhSquared => {
            let scale = (1.0 - value_at_1).sqrt().atanh();
            let t = (x * scale).tanh();
            1.0 - t * t
        }
    }
}

/// Python `tolerance(x, bounds, margin, sigmoid, value_at_margin=0.1)`: 1 inside
/// `bounds = (lower, upper)`, falling off with the distance to the nearest bound, scaled
/// by `margin` (0 outside when `margin == 0`).
///
/// # Panics
/// If `lower > upper` or `margin < 0`, where Python raises `ValueError`: both come from
/// task constants and initial positions, so they signal a bug in a task port.
pub fn tolerance(x: f64, bounds: (f64, f64), margin: f64, sigmoid: Sigmoid) -> f64 {
    tolerance_with(x, bounds, margin, sigmoid, DEFAULT_VALUE_AT_MARGIN)
}

/// [`tolerance`] with an explicit `value_at_margin`.
pub fn tolerance_with(
    x: f64,
    bounds: (f64, f64),
    margin: f64,
    sigmoid: Sigmoid,
    value_at_margin: f64,
) -> f64 {
    let (lower, upper) = bounds;
    assert!(lower <= upper, "Lower bound must be <= upper bound.");
    assert!(
        margin >= 0.0,
        "`margin` must be non-negative. Current value: {margin}"
    );
    let in_bounds = lower <= x && x <= upper;
    if in_bounds {
        1.0
    } else if margin == 0.0 {
        0.0
    } else {
        let d = if x < lower { lower - x } else { x - upper } / margin;
        sigmoids(d, value_at_margin, sigmoid)
    }
}

/// Python `rect_prism_tolerance(curr, zero, one)`: the product of the per-axis fractions
/// from `zero` to `one` when `curr` lies in the box they span, else 1.
pub fn rect_prism_tolerance(curr: &[f64; 3], zero: &[f64; 3], one: &[f64; 3]) -> f64 {
    let in_range = |a: f64, b: f64, c: f64| {
        if c >= b {
            b <= a && a <= c
        } else {
            c <= a && a <= b
        }
    };
    let in_prism = (0..3).all(|i| in_range(curr[i], zero[i], one[i]));
    if in_prism {
        let diff = [one[0] - zero[0], one[1] - zero[1], one[2] - zero[2]];
        let x_scale = (curr[0] - zero[0]) / diff[0];
        let y_scale = (curr[1] - zero[1]) / diff[1];
        let z_scale = (curr[2] - zero[2]) / diff[2];
        x_scale * y_scale * z_scale
    } else {
        1.0
    }
}

/// Python `hamacher_product(a, b)`: the Hamacher t-norm `ab / (a + b - ab)`, 0 when both
/// are 0.
///
/// Python raises `ValueError` unless both lie in [0, 1]; every caller passes tolerance
/// values and clamped gripper efforts, so here that is a debug assertion.
pub fn hamacher_product(a: f64, b: f64) -> f64 {
    debug_assert!(
        (0.0..=1.0).contains(&a) && (0.0..=1.0).contains(&b),
        "a ({a}) and b ({b}) must range between 0 and 1"
    );
    let denominator = a + b - (a * b);
    if denominator > 0.0 {
        (a * b) / denominator
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Expected values computed by the Python reference (metaworld 3.1.1, numpy 2.3.5):
    // $VENV/bin/python -c "from metaworld.utils.reward_utils import *; print(repr(EXPR))"
    // with EXPR given next to each value.

    const PY_LONG_TAIL_OUT: f64 = 0.06639004149377593;
    const PY_LONG_TAIL_BELOW: f64 = 0.8588456712672522;
    const PY_GAUSSIAN: f64 = 0.436515832240166;
    const PY_HYPERBOLIC: f64 = 0.3230459257823191;
    const PY_RECIPROCAL: f64 = 0.15625;
    const PY_COSINE: f64 = 0.5359396798708208;
    const PY_LINEAR: f64 = 0.45999999999999996;
    const PY_QUADRATIC: f64 = 0.676;
    const PY_TANH_SQUARED: f64 = 0.36436441949952547;
    const PY_HAMACHER: f64 = 0.2790697674418604;
    const PY_PRISM: f64 = 0.05;

    #[test]
    fn tolerance_long_tail_matches_python() {
        // tolerance(0.3, bounds=(0, 0.05), margin=0.2, sigmoid='long_tail')
        assert_eq!(
            tolerance(0.3, (0.0, 0.05), 0.2, Sigmoid::LongTail),
            PY_LONG_TAIL_OUT
        );
        // tolerance(0.01, bounds=(0.015, 0.05), margin=0.037, sigmoid='long_tail')
        assert_eq!(
            tolerance(0.01, (0.015, 0.05), 0.037, Sigmoid::LongTail),
            PY_LONG_TAIL_BELOW
        );
        // tolerance(0.03, bounds=(0, 0.05), margin=0.2, sigmoid='long_tail')
        assert_eq!(tolerance(0.03, (0.0, 0.05), 0.2, Sigmoid::LongTail), 1.0);
        // tolerance(0.3, bounds=(0, 0.05), margin=0.0, sigmoid='long_tail')
        assert_eq!(tolerance(0.3, (0.0, 0.05), 0.0, Sigmoid::LongTail), 0.0);
    }

    #[test]
    fn tolerance_other_sigmoids_match_python() {
        let cases = [
            (Sigmoid::Gaussian, PY_GAUSSIAN),
            (Sigmoid::Hyperbolic, PY_HYPERBOLIC),
            (Sigmoid::Reciprocal, PY_RECIPROCAL),
            (Sigmoid::Cosine, PY_COSINE),
            (Sigmoid::Linear, PY_LINEAR),
            (Sigmoid::Quadratic, PY_QUADRATIC),
            (Sigmoid::TanhSquared, PY_TANH_SQUARED),
        ];
        for (sigmoid, expected) in cases {
            // tolerance(0.17, bounds=(0, 0.05), margin=0.2, sigmoid=NAME)
            let got = tolerance(0.17, (0.0, 0.05), 0.2, sigmoid);
            assert!(
                (got - expected).abs() <= 1e-15,
                "{sigmoid:?}: {got} vs Python {expected}"
            );
        }
    }

    #[test]
    fn hamacher_product_matches_python() {
        // hamacher_product(0.3, 0.8)
        assert_eq!(hamacher_product(0.3, 0.8), PY_HAMACHER);
        assert_eq!(hamacher_product(0.0, 0.0), 0.0);
        assert_eq!(hamacher_product(1.0, 0.25), 0.25);
    }

    #[test]
    fn rect_prism_tolerance_matches_python() {
        // rect_prism_tolerance(np.array([0.1,0.2,0.3]), np.array([0.,0.,0.]), np.array([0.4,0.5,0.6]))
        let got = rect_prism_tolerance(&[0.1, 0.2, 0.3], &[0.0; 3], &[0.4, 0.5, 0.6]);
        assert!((got - PY_PRISM).abs() <= 1e-15);
        assert_eq!(
            rect_prism_tolerance(&[0.5, 0.2, 0.3], &[0.0; 3], &[0.4, 0.5, 0.6]),
            1.0
        );
    }

    #[test]
    #[should_panic(expected = "margin")]
    fn negative_margin_is_rejected_like_python() {
        tolerance(0.3, (0.0, 0.05), -0.1, Sigmoid::LongTail);
    }
}

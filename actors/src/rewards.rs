//! dm_control's reward shaping (`dm_control.utils.rewards`): `tolerance` and
//! its sigmoids, for scalars. Same formulas, same defaults.

/// The sigmoid that shapes `tolerance` outside its bounds.
#[derive(Clone, Copy, Debug, PartialEq)]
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

/// dm_control's `_DEFAULT_VALUE_AT_MARGIN`.
pub const DEFAULT_VALUE_AT_MARGIN: f64 = 0.1;

/// `_sigmoids(x, value_at_1, sigmoid)`: 1 at x = 0, `value_at_1` at |x| = 1.
pub fn sigmoid(x: f64, value_at_1: f64, kind: Sigmoid) -> f64 {
    use Sigmoid::*;
    match kind {
        Cosine | Linear | Quadratic => assert!((0.0..1.0).contains(&value_at_1)),
        _ => assert!(value_at_1 > 0.0 && value_at_1 < 1.0),
    }
    match kind {
        Gaussian => {
            let scale = (-2.0 * value_at_1.ln()).sqrt();
            (-0.5 * (x * scale).powi(2)).exp()
        }
        Hyperbolic => {
            let scale = (1.0 / value_at_1).acosh();
            1.0 / (x * scale).cosh()
        }
        LongTail => {
            let scale = (1.0 / value_at_1 - 1.0).sqrt();
            1.0 / ((x * scale).powi(2) + 1.0)
        }
        Reciprocal => {
            let scale = 1.0 / value_at_1 - 1.0;
            1.0 / (x.abs() * scale + 1.0)
        }
        Cosine => {
            let scale = (2.0 * value_at_1 - 1.0).acos() / std::f64::consts::PI;
            let sx = x * scale;
            if sx.abs() < 1.0 {
                (1.0 + (std::f64::consts::PI * sx).cos()) / 2.0
            } else {
                0.0
            }
        }
        Linear => {
            let sx = x * (1.0 - value_at_1);
            if sx.abs() < 1.0 {
                1.0 - sx
            } else {
                0.0
            }
        }
        Quadratic => {
            let sx = x * (1.0 - value_at_1).sqrt();
            if sx.abs() < 1.0 {
                1.0 - sx * sx
            } else {
                0.0
            }
        }
        TanhSquared => {
            let scale = (1.0 - value_at_1).sqrt().atanh();
            1.0 - (x * scale).tanh().powi(2)
        }
    }
}

/// `tolerance(x, bounds, margin, sigmoid, value_at_margin)`: 1 inside the
/// inclusive `bounds`, falling off with the distance to the nearest bound.
pub fn tolerance(
    x: f64,
    bounds: (f64, f64),
    margin: f64,
    kind: Sigmoid,
    value_at_margin: f64,
) -> f64 {
    let (lower, upper) = bounds;
    assert!(lower <= upper, "lower bound must be <= upper bound");
    assert!(margin >= 0.0, "margin must be non-negative");
    let in_bounds = lower <= x && x <= upper;
    if in_bounds {
        1.0
    } else if margin == 0.0 {
        0.0
    } else {
        let d = if x < lower { lower - x } else { x - upper } / margin;
        sigmoid(d, value_at_margin, kind)
    }
}

/// `tolerance` with a margin and the defaults (gaussian, value 0.1 at the margin).
pub fn tol(x: f64, bounds: (f64, f64), margin: f64) -> f64 {
    tolerance(
        x,
        bounds,
        margin,
        Sigmoid::Gaussian,
        DEFAULT_VALUE_AT_MARGIN,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_inside_bounds_and_value_at_margin_outside() {
        assert_eq!(tol(0.5, (0.0, 1.0), 1.0), 1.0);
        for kind in [
            Sigmoid::Gaussian,
            Sigmoid::Hyperbolic,
            Sigmoid::LongTail,
            Sigmoid::Reciprocal,
            Sigmoid::TanhSquared,
        ] {
            let v = tolerance(2.0, (0.0, 1.0), 1.0, kind, 0.1);
            assert!((v - 0.1).abs() < 1e-12, "{kind:?}: {v}");
        }
        for kind in [Sigmoid::Cosine, Sigmoid::Linear, Sigmoid::Quadratic] {
            assert!(
                (tolerance(-1.5, (-0.5, 0.5), 1.0, kind, 0.0)).abs() < 1e-12,
                "{kind:?}"
            );
        }
        assert_eq!(tolerance(1.5, (0.0, 1.0), 0.0, Sigmoid::Gaussian, 0.1), 0.0);
        // Halfway to the margin, gaussian: 0.1^(1/4).
        assert!((tol(1.5, (0.0, 1.0), 1.0) - 0.1f64.powf(0.25)).abs() < 1e-12);
    }
}

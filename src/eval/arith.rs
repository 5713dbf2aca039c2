//! The reference scorer's arithmetic, operation for operation.
//!
//! `evaluate.py` works on raw row-major 4x4 lists of Python floats: products `T_gt @ S` as
//! `sum(a[i][k] * b[k][j])`, RRE from the trace of `R_a^T R_b`, RTE as
//! `sqrt(sum(d ** 2))`. To decide borderline cases the same way (and print the same last
//! digits) these functions do the same operations in the same order, with the same libm calls.
//! Nothing is re-orthonormalised.

/// A row-major 4x4 matrix as 16 numbers.
pub type Mat4 = [f64; 16];

/// Row-major identity.
pub const IDENTITY: Mat4 = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];

/// How Python's built-in `sum()` adds floats, which changed in Python 3.12.
///
/// Only the last bits differ, which matters for thresholds hit exactly and for comparing
/// printed results bit for bit.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Summation {
    /// Left to right, one rounding per addition (Python up to 3.11).
    #[default]
    Sequential,
    /// Neumaier's compensated summation (Python 3.12 and later).
    Compensated,
}

impl Summation {
    /// The summation of a Python interpreter of version `major.minor`.
    pub fn for_python(major: u32, minor: u32) -> Self {
        if (major, minor) >= (3, 12) { Summation::Compensated } else { Summation::Sequential }
    }

    /// `sum(xs)` of floats as that Python computes it (`0.0` for no terms; Python's int `0`).
    pub fn sum(self, xs: impl IntoIterator<Item = f64>) -> f64 {
        let mut it = xs.into_iter();
        // sum() starts from the int 0: the first float becomes 0 + x (which turns -0.0 into 0.0).
        let Some(first) = it.next() else { return 0.0 };
        let mut f = 0.0 + first;
        match self {
            Summation::Sequential => {
                for x in it {
                    f += x;
                }
                f
            }
            Summation::Compensated => {
                let mut c = 0.0;
                for x in it {
                    let t = f + x;
                    if f.abs() >= x.abs() {
                        c += (f - t) + x;
                    } else {
                        c += (x - t) + f;
                    }
                    f = t;
                }
                // CPython skips a zero or non-finite compensation.
                if c != 0.0 && c.is_finite() {
                    f += c;
                }
                f
            }
        }
    }
}

/// `mul(a, b)` of evaluate.py: the row-major product, each entry a 4-term `sum()`.
pub fn mul(a: &Mat4, b: &Mat4, s: Summation) -> Mat4 {
    let mut out = [0.0; 16];
    for i in 0..4 {
        for j in 0..4 {
            out[i * 4 + j] = s.sum((0..4).map(|k| a[i * 4 + k] * b[k * 4 + j]));
        }
    }
    out
}

/// Python's `min(hi, max(lo, ...))` as written in evaluate.py: `max(-1.0, min(1.0, x))`.
/// Unlike `f64::clamp`, a NaN comes out as 1.0 (Python's `min` keeps its first argument when a
/// comparison is false).
fn py_clamp_unit(x: f64) -> f64 {
    let m = if x < 1.0 { x } else { 1.0 };
    if m > -1.0 { m } else { -1.0 }
}

/// `math.degrees`: CPython multiplies by `180.0 / pi`.
pub fn degrees(rad: f64) -> f64 {
    const RAD_TO_DEG: f64 = 180.0 / std::f64::consts::PI;
    rad * RAD_TO_DEG
}

/// `rre_deg(a, b)`: the angle of `R_a^T R_b` in degrees, from the trace summed in
/// evaluate.py's order (column by column).
pub fn rre_deg(a: &Mat4, b: &Mat4, s: Summation) -> f64 {
    let tr = s.sum((0..3).flat_map(|i| (0..3).map(move |k| a[k * 4 + i] * b[k * 4 + i])));
    let c = py_clamp_unit((tr - 1.0) / 2.0);
    degrees(c.acos())
}

/// Python's `d ** 2` for a float: 0, NaN and infinity are special-cased by CPython, the rest is
/// libm's `pow` of the absolute value (which is not always the correctly rounded `d * d`).
fn py_square(d: f64) -> f64 {
    if d == 0.0 {
        return 0.0;
    }
    if !d.is_finite() {
        return d * d;
    }
    // black_box keeps the compiler from turning pow(x, 2) into x * x.
    d.abs().powf(std::hint::black_box(2.0))
}

/// `rte(a, b)`: distance between the translations (metres).
pub fn rte(a: &Mat4, b: &Mat4, s: Summation) -> f64 {
    s.sum((0..3).map(|i| py_square(a[i * 4 + 3] - b[i * 4 + 3]))).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summation_modes_match_python_examples() {
        // Python 3.11: sum([0.1] * 10) == 0.9999999999999999; 3.12: 1.0.
        assert_eq!(Summation::Sequential.sum([0.1; 10]), 0.9999999999999999);
        assert_eq!(Summation::Compensated.sum([0.1; 10]), 1.0);
        assert_eq!(Summation::Sequential.sum([1e16, 1.0, -1e16]), 0.0);
        assert_eq!(Summation::Compensated.sum([1e16, 1.0, -1e16]), 1.0);
        // The compensation is not applied when it is not finite.
        assert_eq!(Summation::Compensated.sum([f64::INFINITY, 1.0]), f64::INFINITY);
        assert!(Summation::Compensated.sum([f64::NAN, 1.0]).is_nan());
        for s in [Summation::Sequential, Summation::Compensated] {
            assert!(s.sum([-0.0]).is_sign_positive());
            assert_eq!(s.sum(std::iter::empty()), 0.0);
        }
        assert_eq!(Summation::for_python(3, 11), Summation::Sequential);
        assert_eq!(Summation::for_python(3, 12), Summation::Compensated);
    }

    #[test]
    fn rre_and_rte_of_known_poses() {
        let th = 30f64.to_radians();
        let (c, s) = (th.cos(), th.sin());
        let b = [c, -s, 0.0, 0.3, s, c, 0.0, 0.0, 0.0, 0.0, 1.0, -0.4, 0.0, 0.0, 0.0, 1.0];
        assert!((rre_deg(&IDENTITY, &b, Summation::Sequential) - 30.0).abs() < 1e-12);
        assert_eq!(rte(&IDENTITY, &b, Summation::Sequential), 0.5);
        // A NaN trace is clamped to 1 by Python's min/max, hence RRE 0.
        let mut n = IDENTITY;
        n[0] = f64::NAN;
        assert_eq!(rre_deg(&IDENTITY, &n, Summation::Sequential), 0.0);
        assert_eq!(degrees(std::f64::consts::PI), 180.0);
        assert_eq!(degrees(1.0), 1f64.to_degrees());
    }

    #[test]
    fn product_is_row_major() {
        let t = [1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 2.0, 0.0, 0.0, 1.0, 3.0, 0.0, 0.0, 0.0, 1.0];
        let rz = [0.0, -1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let p = mul(&t, &rz, Summation::Sequential);
        assert_eq!(p, [0.0, -1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 2.0, 0.0, 0.0, 1.0, 3.0, 0.0, 0.0, 0.0, 1.0]);
    }
}

//! χ² quantiles for the gates: exact for 2 degrees of freedom (the SRE pair), otherwise
//! Wilson–Hilferty (within 1.5 % of the exact value for 5..29 dof at p ≥ 0.99).

/// Standard normal quantile (Acklam's rational approximation, |error| < 1.2e−9).
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.383577518672690e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

pub fn quantile(dof: usize, p: f64) -> f64 {
    if dof == 2 {
        return -2.0 * (1.0 - p).ln();
    }
    let k = dof as f64;
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + normal_quantile(p) * a.sqrt()).powi(3)
}

#[cfg(test)]
mod tests {
    #[test]
    fn known_values() {
        // scipy.stats.chi2.ppf
        for &(dof, p, x) in &[
            (2, 0.999, 13.8155),
            (5, 0.999, 20.5150),
            (13, 0.999, 34.5282),
            (5, 0.99, 15.0863),
            (29, 0.999, 58.3012),
        ] {
            let q = super::quantile(dof, p);
            assert!((q - x).abs() / x < 0.015, "{dof} {p}: {q} vs {x}");
        }
    }
}

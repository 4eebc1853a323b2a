//! Argument parsers that name the argument and its range on bad input.

/// Parses a finite `f64` inside `[lo, hi]`.
pub fn finite_in(s: &str, lo: f64, hi: f64) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number; expected a value in [{lo}, {hi}]"))?;
    if !v.is_finite() {
        return Err(format!(
            "`{s}` is not finite; expected a value in [{lo}, {hi}]"
        ));
    }
    if v < lo || v > hi {
        return Err(format!(
            "{v} is out of range; expected a value in [{lo}, {hi}]"
        ));
    }
    Ok(v)
}

/// `--vp`: push speed in m/s.
pub fn vp(s: &str) -> Result<f64, String> {
    finite_in(s, 0.0, 0.6)
}

/// `--vk`: hip drive in rad/s.
pub fn vk(s: &str) -> Result<f64, String> {
    finite_in(s, 0.0, 7.0)
}

/// `--sa`: target hip angle in rad.
pub fn sa(s: &str) -> Result<f64, String> {
    finite_in(s, 0.0, std::f64::consts::FRAC_PI_3)
}

/// `--theta-dot0`: initial stance angular velocity in rad/s.
pub fn theta_dot0(s: &str) -> Result<f64, String> {
    finite_in(s, 0.0, 10.0)
}

/// A count of at least 1.
pub fn count(s: &str) -> Result<u64, String> {
    let v: u64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a whole number >= 1"))?;
    if v == 0 {
        return Err("must be at least 1".into());
    }
    Ok(v)
}

/// Frames per second of `biped render`, in [1, 240].
pub fn fps(s: &str) -> Result<f64, String> {
    finite_in(s, 1.0, 240.0)
}

/// A duration in seconds, in (0, 86400].
pub fn seconds(s: &str) -> Result<f64, String> {
    let v = finite_in(s, 0.0, 86_400.0)?;
    if v == 0.0 {
        return Err("0 is out of range; expected a number of seconds in (0, 86400]".into());
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_and_non_finite_are_refused() {
        assert_eq!(vp("0.1"), Ok(0.1));
        assert!(vp("0.61").unwrap_err().contains("[0, 0.6]"));
        assert!(vp("NaN").unwrap_err().contains("not finite"));
        assert!(vk("inf").is_err());
        assert!(vk("-0.1").is_err());
        assert!(sa("1.1").is_err());
        assert!(sa("1.04").is_ok());
        assert!(theta_dot0("abc").unwrap_err().contains("not a number"));
        assert!(count("0").is_err());
        assert_eq!(count("12"), Ok(12));
    }
}

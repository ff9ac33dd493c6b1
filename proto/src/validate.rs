//! Invariants checked on every decode and every encode: numbers are finite, sizes agree.
//! Semantic checks that depend on configuration (workspace limits, quaternion norm
//! tolerance) belong to the consumer — the safety filter — not to the wire.

use crate::error::Invalid;

/// A message that can check its own invariants.
pub trait Validate {
    fn validate(&self) -> Result<(), Invalid>;
}

/// Every value of `xs` is finite.
pub fn finite(field: &str, xs: &[f64]) -> Result<(), Invalid> {
    match xs.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(i) => Err(Invalid::new(
            format!("{field}[{i}]"),
            format!("is {} (not finite)", xs[i]),
        )),
    }
}

/// Every value of `xs` is finite (single-precision fields).
pub fn finite_f32(field: &str, xs: &[f32]) -> Result<(), Invalid> {
    match xs.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(i) => Err(Invalid::new(
            format!("{field}[{i}]"),
            format!("is {} (not finite)", xs[i]),
        )),
    }
}

/// `x` lies in `[lo, hi]` (and so is finite).
pub fn in_range(field: &str, x: f64, lo: f64, hi: f64) -> Result<(), Invalid> {
    if x.is_finite() && (lo..=hi).contains(&x) {
        Ok(())
    } else {
        Err(Invalid::new(field, format!("is {x}, outside [{lo}, {hi}]")))
    }
}

/// A gripper action is exactly +1 (close) or −1 (open).
pub fn gripper_action(field: &str, a: i8) -> Result<(), Invalid> {
    if a == 1 || a == -1 {
        Ok(())
    } else {
        Err(Invalid::new(
            field,
            format!("is {a}; must be +1 (close) or -1 (open)"),
        ))
    }
}

/// A free-text or id field is not absurdly long (keeps a hostile payload from ballooning logs).
pub fn short_text(field: &str, s: &str, max_len: usize) -> Result<(), Invalid> {
    if s.len() <= max_len {
        Ok(())
    } else {
        Err(Invalid::new(
            field,
            format!("is {} bytes long; at most {max_len}", s.len()),
        ))
    }
}

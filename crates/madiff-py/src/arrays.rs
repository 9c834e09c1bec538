//! Flat arrays with their shapes, as NumPy hands them over (C order), and the checks that name
//! the argument and the expected layout.

use crate::error::{BindError, Result};

/// A C-ordered array: its values and its shape.
#[derive(Debug, Clone, PartialEq)]
pub struct Array<T> {
    /// The values, last axis fastest.
    pub data: Vec<T>,
    /// The shape.
    pub shape: Vec<usize>,
}

impl<T> Array<T> {
    /// An array of `shape` over `data`; errors (naming `field`) when the sizes disagree.
    pub fn new(field: &str, data: Vec<T>, shape: Vec<usize>) -> Result<Self> {
        let n: usize = shape.iter().product();
        if n != data.len() {
            return Err(BindError::input(field, format!("{} values for shape {shape:?}", data.len())));
        }
        Ok(Self { data, shape })
    }
}

/// Checks that `shape` is `pattern` (`None`: any size), naming `field` and the layout `layout`
/// (such as "(T, 2)") in the error.
pub fn expect(field: &str, shape: &[usize], pattern: &[Option<usize>], layout: &str) -> Result<()> {
    let ok =
        shape.len() == pattern.len() && shape.iter().zip(pattern).all(|(s, p)| p.is_none_or(|p| *s == p));
    if ok {
        Ok(())
    } else {
        Err(BindError::input(field, format!("shape {shape:?}, expected {layout}")))
    }
}

/// Checks that every value is finite, naming `field` and the flat index of the first that is not.
pub fn finite_f32(field: &str, values: &[f32]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(BindError::input(field, format!("non-finite value at flat index {i}"))),
        None => Ok(()),
    }
}

/// As [`finite_f32`] for f64 values.
pub fn finite_f64(field: &str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(BindError::input(field, format!("non-finite value at flat index {i}"))),
        None => Ok(()),
    }
}

/// Points `[x, y]` of a flat `(…, 2)` slice.
pub fn points(values: &[f32]) -> Vec<[f32; 2]> {
    values.chunks_exact(2).map(|p| [p[0], p[1]]).collect()
}

/// 3×3 matrices of a flat `(…, 3, 3)` slice.
pub fn matrices(values: &[f64]) -> Vec<[[f64; 3]; 3]> {
    values.chunks_exact(9).map(|m| [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_are_checked_by_pattern() {
        assert!(expect("w", &[4, 2], &[None, Some(2)], "(T, 2)").is_ok());
        let e = expect("waypoints", &[4, 3], &[None, Some(2)], "(T, 2)").unwrap_err();
        assert_eq!(e.message, "waypoints: shape [4, 3], expected (T, 2)");
        assert!(expect("w", &[4], &[None, Some(2)], "(T, 2)").is_err());
        assert!(Array::new("a", vec![1.0f32; 5], vec![2, 2]).is_err());
    }

    #[test]
    fn non_finite_values_are_named() {
        let e = finite_f32("waypoints", &[0.0, f32::NAN]).unwrap_err();
        assert!(e.message.contains("waypoints") && e.message.contains("index 1"), "{}", e.message);
        assert_eq!(matrices(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])[0][1][1], 1.0);
    }
}

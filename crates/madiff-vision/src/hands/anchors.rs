//! The palm detector's SSD anchors (MediaPipe's scheme for the 192×192 full model): a 24×24 grid
//! with 2 anchors per cell (stride 8), then a 12×12 grid with 6 (three stride-16 layers of 2),
//! 2016 in all; fixed anchor size, so each anchor is only a centre in `[0, 1]`.

/// The anchor centres `(x, y)`, as fractions of the 192×192 input, in the detector's output order.
pub fn palm_anchors() -> Vec<(f32, f32)> {
    let mut anchors = Vec::with_capacity(2016);
    for (grid, per_cell) in [(24usize, 2usize), (12, 6)] {
        for y in 0..grid {
            for x in 0..grid {
                let centre = ((x as f32 + 0.5) / grid as f32, (y as f32 + 0.5) / grid as f32);
                anchors.extend(std::iter::repeat_n(centre, per_cell));
            }
        }
    }
    anchors
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn there_are_2016_anchors_in_grid_order() {
        let a = palm_anchors();
        assert_eq!(a.len(), 2016);
        assert_eq!(a[0], (0.5 / 24.0, 0.5 / 24.0));
        assert_eq!(a[1], a[0]);
        assert_eq!(a[2], (1.5 / 24.0, 0.5 / 24.0));
        assert_eq!(a[1152], (0.5 / 12.0, 0.5 / 12.0));
        assert_eq!(a[2015], (11.5 / 12.0, 11.5 / 12.0));
    }
}

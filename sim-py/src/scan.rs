//! What the lidar agent sees: the sim's 360-degree scan (sim::lidar, the sim's beam angles
//! `-pi + (i + 0.5) 2pi / beams`), reduced to the blob's beam count by the nearest return of
//! each group of adjacent beams (the group's centre is the coarse beam's angle, and the
//! nearest return is the safe summary), then as the link carries it: u16 millimetres, read
//! back as metres. No return is the max range.

/// The link's value of one range: `round(r * 1000)` mm clipped to u16, as metres.
pub fn link_range(r: f64) -> f32 {
    let mm = (r * 1000.0).round().clamp(0.0, f64::from(u16::MAX)) as u16;
    f32::from(mm) / 1000.0
}

/// `ranges` (the sim's beams) to `beams` link ranges; `None` unless `beams` divides them.
pub fn policy_scan(ranges: &[f64], beams: usize) -> Option<Vec<f32>> {
    if beams == 0 || !ranges.len().is_multiple_of(beams) {
        return None;
    }
    let group = ranges.len() / beams;
    Some(
        ranges
            .chunks(group)
            .map(|g| link_range(g.iter().copied().fold(f64::INFINITY, f64::min)))
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn groups_keep_the_nearest_return_in_millimetres() {
        let r = [1.0, 0.5004, 8.0, 8.0, 2.0, 3.0];
        assert_eq!(policy_scan(&r, 3), Some(vec![0.5, 8.0, 2.0]));
        assert_eq!(policy_scan(&r, 6).unwrap()[1], 0.5);
        assert_eq!(policy_scan(&r, 4), None);
        assert_eq!(link_range(70.0), 65.535);
        assert_eq!(link_range(-1.0), 0.0);
    }
}

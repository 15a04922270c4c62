//! What the lidar agent sees: the sim's 360-degree scan reduced to the blob's beams and
//! rounded to the link's millimetres by sim's `agent_scan` (the deployed path's own code),
//! read back as metres as the controller reads the `Scan` message.

use sim::agent_scan::agent_scan_mm;

/// `ranges` (the sim's beams, m) to `beams` link ranges (m); `None` unless `beams` divides
/// them.
pub fn policy_scan(ranges: &[f64], beams: usize) -> Option<Vec<f32>> {
    agent_scan_mm(ranges, beams).map(|mm| mm.iter().map(|&v| f32::from(v) / 1000.0).collect())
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
        assert_eq!(policy_scan(&[70.0], 1), Some(vec![65.535]));
    }
}

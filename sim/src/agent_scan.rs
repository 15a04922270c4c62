//! The lidar agent's observation from the sim's scan (weights/README.md, "The lidar scan"):
//! the N sim beams reduced to the agent's B (N a multiple of B) by the nearest return of each
//! sector of N / B beams, centred on the agent beam's angle, then rounded to the link's
//! u16 millimetres. The trainer's `model.downsample_scan` and `model.link_ranges` are the same
//! two steps, so training and deployment see the same numbers.

/// The agent's B ranges in millimetres from `ranges` (metres), or `None` when the sim's beam
/// count is not a multiple of B.
pub fn agent_scan_mm(ranges: &[f64], beams: usize) -> Option<Vec<u16>> {
    if beams == 0 || ranges.is_empty() || !ranges.len().is_multiple_of(beams) {
        return None;
    }
    let sector = ranges.len() / beams;
    Some(
        ranges
            .chunks_exact(sector)
            .map(|s| to_link_mm(s.iter().copied().fold(f64::INFINITY, f64::min)))
            .collect(),
    )
}

/// A range (m) as the link carries it: whole millimetres, clipped to a u16 (65.535 m).
pub fn to_link_mm(range_m: f64) -> u16 {
    let mm = (range_m * 1000.0).round();
    if mm.is_nan() {
        0
    } else {
        mm.clamp(0.0, f64::from(u16::MAX)) as u16
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sectors_take_their_nearest_return_in_beam_order() {
        let ranges: Vec<f64> = (0..12).map(|i| 1.0 + f64::from(i) * 0.25).collect();
        assert_eq!(
            agent_scan_mm(&ranges, 4),
            Some(vec![1000, 1750, 2500, 3250])
        );
        assert_eq!(agent_scan_mm(&ranges, 12).unwrap()[11], 3750);
        assert_eq!(agent_scan_mm(&ranges, 5), None);
        assert_eq!(agent_scan_mm(&ranges, 0), None);
    }

    #[test]
    fn ranges_round_to_whole_millimetres_within_a_u16() {
        assert_eq!(to_link_mm(1.2344), 1234);
        assert_eq!(to_link_mm(1.2346), 1235);
        assert_eq!(to_link_mm(-0.1), 0);
        assert_eq!(to_link_mm(70.0), u16::MAX);
        assert_eq!(to_link_mm(f64::NAN), 0);
    }
}

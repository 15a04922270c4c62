//! Episodes: a start pose and goal drawn on a world's free space with a geodesic distance in
//! the configured range.

use nalgebra::{Isometry2, Vector2};
use seeded::Rng;

use crate::config::EpisodeConfig;
use crate::world::{path_length, DistanceField, World};

/// One episode's task and what the metrics need from the planner.
#[derive(Clone, Debug)]
pub struct EpisodeSpec {
    pub start: Isometry2<f64>,
    pub goal: Vector2<f64>,
    pub field: DistanceField,
    /// The shortest path (string-pulled) and its length, for SPL and SCT.
    pub shortest_path: Vec<Vector2<f64>>,
    pub geodesic: f64,
}

/// Draws an episode in `world`, or `None` if 64 goals in a row had no start in range.
pub fn sample(world: &World, c: &EpisodeConfig, rng: &mut Rng) -> Option<EpisodeSpec> {
    let free: Vec<_> = world
        .inflated
        .cells()
        .filter(|&cell| !world.inflated.is_occupied(cell))
        .collect();
    if free.is_empty() {
        return None;
    }
    for _ in 0..64 {
        let goal = world.inflated.center(free[rng.below(free.len())]);
        let field = DistanceField::new(&world.inflated, goal);
        let starts: Vec<_> = free
            .iter()
            .copied()
            .filter(|&cell| (c.min_geodesic..=c.max_geodesic).contains(&field.at_cell(cell)))
            .collect();
        if starts.is_empty() {
            continue;
        }
        let start = world.inflated.center(starts[rng.below(starts.len())]);
        let heading = f64::from(rng.uniform()) * std::f64::consts::PI;
        let Some(shortest_path) = field.shortest_path(start, goal) else {
            continue;
        };
        let geodesic = path_length(&shortest_path);
        return Some(EpisodeSpec {
            start: Isometry2::new(start, heading),
            goal,
            field,
            shortest_path,
            geodesic,
        });
    }
    None
}

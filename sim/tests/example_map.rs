//! The shipped map_server example loads and is navigable.

use nalgebra::Vector2;
use sim::world::{map_server, DistanceField};

#[test]
fn shipped_map_server_example_loads() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("maps/example.yaml");
    let g = map_server::load(&path).unwrap();
    assert_eq!((g.width(), g.height()), (160, 120));
    assert_eq!(g.resolution(), 0.05);
    assert_eq!(g.origin(), Vector2::new(-4.0, -3.0));
    // The table, the grey (unknown) patch and the walls are occupied; the rooms are free.
    assert!(g.is_occupied(g.cell_of(Vector2::new(1.6 - 4.0, 1.5 - 3.0))));
    assert!(g.is_occupied(g.cell_of(Vector2::new(6.25 - 4.0, 1.25 - 3.0))));
    assert!(g.is_occupied(g.cell_of(Vector2::new(4.0 - 4.0, 3.5 - 3.0))));
    // Left room to right room through the door, and up through the corridor.
    let inflated = g.inflate(0.3);
    let (a, b) = (Vector2::new(-3.4, -2.4), Vector2::new(3.0, -2.0));
    let f = DistanceField::new(&inflated, b);
    let d = f.at(a);
    assert!(d.is_finite() && d > 6.0 && d < 7.5, "{d}");
    let up = f.at(Vector2::new(0.0, 2.3));
    assert!(up.is_finite(), "corridor unreachable");
}

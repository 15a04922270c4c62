//! Root package of the navpolicy workspace: it exists to hold the cross-crate integration
//! tests in `tests/` and the benchmarks in `benches/`.

//! Test helpers shared by navpolicy's tests: the small agent the closed-loop and link tests
//! drive with ([`small_agent`]), and, so that a test names one crate, the seeded streams
//! (`seeded`: [`Rng`], [`random_blob`], [`random_frame`]) and the link fault model
//! (`link-model`: [`FaultInjector`], [`FaultRates`]) that production code uses too.
//!
//! Nothing here is a dependency of production code: what `policy-tools`, the simulation and
//! the link need lives in those crates.

pub use link_model::{FaultInjector, FaultRates, Injected};
pub use seeded::{random_blob, random_frame, Init, Rng, PAPER_ACTIONS, STOP_ACTION};

use policy_core::{Activation, Config, Projector};

/// The small agent the closed-loop tests drive with: `projector` over `tokens` x `embed_dim`
/// features, visual width 32, H = 32, 2 layers, the paper's 28 actions, a value head.
pub fn small_agent(projector: Projector, tokens: usize, embed_dim: usize) -> Config {
    Config {
        projector,
        tokens,
        embed_dim,
        visual_dim: 32,
        odom_dim: 8,
        num_actions: 28,
        action_embed_dim: 8,
        goal_dim: 8,
        hidden_size: 32,
        num_layers: 2,
        activation: Activation::Relu,
        has_value_head: true,
        reset_radius: 2.0,
    }
}

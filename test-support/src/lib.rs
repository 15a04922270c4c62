//! Test helpers shared by navpolicy's tests: the small agent the closed-loop and link tests
//! drive with ([`small_agent`]) and its lidar blob ([`lidar_blob`]), and, so that a test names one crate, the seeded streams
//! (`seeded`: [`Rng`], [`random_blob`], [`random_frame`]) and the link fault model
//! (`link-model`: [`FaultInjector`], [`FaultRates`]) that production code uses too.
//!
//! Nothing here is a dependency of production code: what `policy-tools`, the simulation and
//! the link need lives in those crates.

pub use link_model::{FaultInjector, FaultRates, Injected};
pub use seeded::{random_blob, random_frame, Init, Rng, PAPER_ACTIONS, STOP_ACTION};

use policy_core::{Activation, AlignedBuf, Config, Conv1d, ConvStack, Projector};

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

/// The beams of [`lidar_blob`]'s scan (the trained agent's 72).
pub const LIDAR_BEAMS: usize = 72;

/// The small lidar agent sim's and sim-batch's tests drive with, as a blob: [`small_agent`]
/// behind three convs (4, 8, 8 channels, kernels 5, 5, 3, stride 2) over [`LIDAR_BEAMS`]
/// beams, seed 11, the driving init.
pub fn lidar_blob() -> AlignedBuf {
    let conv = |channels, kernel, stride| Conv1d {
        channels,
        kernel,
        stride,
    };
    let convs =
        ConvStack::new(&[conv(4, 5, 2), conv(8, 5, 2), conv(8, 3, 2)]).expect("three valid convs");
    let config = small_agent(Projector::Lidar { convs }, LIDAR_BEAMS, 1);
    AlignedBuf::from_bytes(&random_blob(&config, 11, &Init::DRIVING))
}

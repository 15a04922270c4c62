//! The fixed dimensions and the limits of every config: leaf constants that the config, the
//! blob format and the errors all name, so that none of them has to import another for them.

/// Odometry input: x, y, theta, v, w relative to the episode start.
pub const ODOM_INPUTS: usize = 5;
/// Goal input: r, cos phi, sin phi.
pub const GOAL_INPUTS: usize = 3;
/// The auxiliary head estimates the relative goal (2 values).
pub const AUX_OUTPUTS: usize = 2;

/// Upper bounds that keep every size computation far from overflow and let callers size
/// fixed arrays. They are far above the paper's configuration.
pub const MAX_LAYERS: usize = 4;
pub const MAX_ACTIONS: usize = 64;
pub const MAX_TOKENS: usize = 4096;
pub const MAX_EMBED: usize = 4096;
pub const MAX_WIDTH: usize = 8192;
pub const MAX_READOUTS: usize = 64;
pub const MAX_HEADS: usize = 64;
/// Lidar encoder limits: conv layers, channels per layer, kernel width, stride (the record
/// stores each kernel and stride in a byte and each channel count in a u16).
pub const MAX_CONV_LAYERS: usize = 4;
pub const MAX_CONV_CHANNELS: usize = 256;
pub const MAX_CONV_KERNEL: usize = 63;
pub const MAX_CONV_STRIDE: usize = 16;

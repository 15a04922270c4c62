//! # policy-core
//!
//! The navigation agent of "A scalar per patch from pre-trained ViTs enables fast moving
//! navigation in the real world" as the robot runs it: projector (CAP, PAP, LPR, PCA, SAP),
//! state encoders, a GRU and linear heads, over f16 weights read in place from a validated blob,
//! with f32 activations and accumulation.
//!
//! `#![no_std]`, no allocation, no panics on any input: the caller owns every buffer (sized by
//! [`Requirements`]), every input is checked, and a refused step changes nothing.
//!
//! ```no_run
//! # fn demo(blob: &[u8], frame: &[f32]) -> Result<(), Box<dyn std::error::Error>> {
//! use policy_core::{Episode, Features, Model, Odometry, PolarGoal};
//! let model = Model::from_bytes(blob).map_err(|e| e.to_string())?;
//! let req = model.requirements();
//! let (mut scratch, mut hidden) = (vec![0.0; req.scratch_f32], vec![0.0; req.hidden_f32]);
//! let mut episode = Episode::new(model.config(), &mut hidden).map_err(|e| e.to_string())?;
//! episode.start(PolarGoal { r: 5.0, phi: 0.3 }).map_err(|e| e.to_string())?;
//! // Stream the frame's tokens as they arrive ...
//! let mut f = model.begin_frame(&mut scratch).map_err(|e| e.to_string())?;
//! for token in frame.chunks(model.config().embed_dim) {
//!     f.push(Features::F32(token)).map_err(|e| e.to_string())?;
//! }
//! let out = f.step(&mut episode, &Odometry::default()).map_err(|e| e.to_string())?;
//! println!("action {} -> v {} w {}", out.action, out.velocity.0, out.velocity.1);
//! # Ok(()) }
//! ```
#![no_std]
#![deny(unsafe_op_in_unsafe_fn)]

#[cfg(any(feature = "std", test))]
extern crate std;

#[cfg(feature = "std")]
mod aligned_buf;
pub mod blob;
pub mod checksum;
pub mod config;
mod episode;
mod error;
mod kernels;
mod limits;
pub mod maps;
mod math;
mod model;
mod probe;
mod projector;
mod recurrent;
mod sizing;
mod step;
mod two_core;

#[cfg(feature = "std")]
pub use aligned_buf::AlignedBuf;
pub use config::{Activation, AttentionScore, Config, Conv1d, ConvStack, Projector};
pub use episode::{Episode, Odometry, PolarGoal, Pose};
pub use error::{BlobError, ConfigError, StepError};
pub use kernels::{backend, Backend, PerDtype, Target};
pub use model::Model;
pub use probe::EncoderInputs;
pub use recurrent::{HiddenProducts, StepOutput};
pub use sizing::Requirements;
pub use step::{Features, Frame, Projected};

/// What a benchmark measures a step against: reading the weights once is the physical floor
/// of a step (`policy-tools bench` on the host; on a controller, the flash's read rate). Not
/// part of the runtime: only with the `bench` feature (host-tools, the firmware's benchmark
/// mode and the root package's Criterion benches turn it on).
#[cfg(feature = "bench")]
pub mod bench_support {
    /// XOR of every 8-byte word of `bytes`: reads each byte once, as fast as this core can.
    pub fn read_floor(bytes: &[u8]) -> u64 {
        crate::kernels::xor_read(bytes)
    }

    /// How many f16 values the kernels widen differently from `half`'s software conversion
    /// (0 expected): the on-target check of the FPU conversion the Cortex-M kernels use.
    pub fn f16_widening_mismatches() -> u32 {
        crate::kernels::f16_widening_mismatches()
    }

    /// The Cortex-M int8 GEMVs (DSP extension, Helium) against their portable integer twin
    /// (bit for bit) and that twin against the f32 kernel (within its quantisation bound).
    #[cfg(arm_dsp)]
    pub use crate::kernels::{int8_kernel_check, Int8Check};

    /// The attention's float kernels (scores, pooling, `exp`: Helium's on the M55) against
    /// their bounds and the blocking.
    pub use crate::kernels::{attention_kernel_check, AttentionCheck};

    /// The int8q products through the portable integer twin (or back to this machine's
    /// kernel), for the whole process: a whole model's reference for the dispatch.
    pub use crate::kernels::set_int8q_portable;

    /// `y = W_hh x + b_hh` of the first GRU layer (`3H x H`, the step's largest product
    /// with the input-side one), for a benchmark of one GEMV of the GRU's shape; returns
    /// its rows and columns (and does nothing past the buffers' lengths).
    pub fn gru_hidden_gemv(model: &crate::Model<'_>, x: &[f32], y: &mut [f32]) -> (usize, usize) {
        let g = &model.gru[0];
        g.w_hh.gemv(x, g.b_hh, y);
        (g.w_hh.rows(), g.w_hh.cols())
    }
}

/// A blob embedded in firmware with `include_bytes!`, aligned so its tensors can be read in
/// place: `static BLOB: &AlignedBlob<[u8]> = &AlignedBlob(*include_bytes!("model.blob"));`
#[repr(C, align(64))]
pub struct AlignedBlob<B: ?Sized>(pub B);

impl<B: AsRef<[u8]> + ?Sized> AlignedBlob<B> {
    pub fn bytes(&self) -> &[u8] {
        self.0.as_ref()
    }
}

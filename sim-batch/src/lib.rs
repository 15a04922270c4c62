//! # sim-batch
//!
//! What training needs from the simulator, without Python: [`batch`] runs episodes of sim's
//! worlds in lock-step (one decision call per agent step for all active episodes, each action
//! through sim's supervised loop, the expert's label and the paper's reward beside it),
//! [`scan`] reduces the plant's scan as the link carries it, and [`state_replay`] steps
//! policy-core on recorded states. `sim-py` is the PyO3 layer over it; keeping this crate in the
//! workspace is what lets `scripts/test.sh` check the binding's episodes against sim's own
//! without a Python interpreter.

pub mod batch;
pub mod scan;
pub mod state_replay;

//! What differs between the two boards: peripheral addresses, interrupt lines, clocks, and
//! where QEMU's loader may place a blob (boards/*/memory.x holds the memory map).

#[cfg(all(feature = "mps2-an500", feature = "mps3-an547"))]
compile_error!("enable one board feature, not both");

#[cfg(feature = "mps2-an500")]
mod consts {
    pub const NAME: &str = "mps2-an500 (Cortex-M7)";
    /// CMSDK APB UART0: the link to the host.
    pub const LINK_UART: usize = 0x4000_4000;
    /// CMSDK APB UART1: the poll log the host replays (firmware/README.md).
    pub const LOG_UART: usize = 0x4000_5000;
    /// UART0's receive interrupt (AN385/AN500 interrupt map).
    pub const LINK_RX_IRQ: u16 = 0;
    /// SYSCLK, which QEMU also feeds to SysTick's processor clock.
    pub const CORE_HZ: u32 = 25_000_000;
    /// QEMU's loader may put an external blob image here (16 MiB "mps.ram").
    pub const EXTERNAL_SLOT: usize = 0x6000_0000;
    pub const EXTERNAL_SLOT_BYTES: usize = 16 << 20;
    /// The two model slots (issue 26, firmware/README.md): slot 0 is the loader's image after
    /// its 64-byte header, up to 7.5 MiB from 0x60000000; slot 1 the next 7.5 MiB.
    #[cfg_attr(not(feature = "signed-blobs"), allow(dead_code))]
    pub const MODEL_SLOTS: [(usize, usize); 2] =
        [(0x6000_0040, (15 << 19) - 0x40), (0x6078_0000, 15 << 19)];
    /// The trusted record's two copies, 4 KiB each, in the last MiB of "mps.ram".
    #[cfg_attr(not(feature = "signed-blobs"), allow(dead_code))]
    pub const RECORD_COPIES: [usize; 2] = [0x60F0_0000, 0x60F0_1000];
}

#[cfg(feature = "mps3-an547")]
mod consts {
    pub const NAME: &str = "mps3-an547 (Cortex-M55)";
    /// UART0 at its Secure alias (the core runs Secure).
    pub const LINK_UART: usize = 0x5930_3000;
    pub const LOG_UART: usize = 0x5930_4000;
    /// UART0's receive interrupt (SSE-300 expansion interrupts: UART n RX = 33 + 2n).
    pub const LINK_RX_IRQ: u16 = 33;
    pub const CORE_HZ: u32 = 32_000_000;
    /// The Secure 256 MiB window of the DDR4.
    pub const EXTERNAL_SLOT: usize = 0x7000_0000;
    pub const EXTERNAL_SLOT_BYTES: usize = 256 << 20;
    /// The two model slots (issue 26, firmware/README.md), 64 MiB each (the paper-size blob is
    /// ~34 MB): slot 0 is the loader's image after its 64-byte header, slot 1 the next 64 MiB.
    #[cfg_attr(not(feature = "signed-blobs"), allow(dead_code))]
    pub const MODEL_SLOTS: [(usize, usize); 2] =
        [(0x7000_0040, (64 << 20) - 0x40), (0x7400_0000, 64 << 20)];
    /// The trusted record's two copies, 4 KiB each, after the slots.
    #[cfg_attr(not(feature = "signed-blobs"), allow(dead_code))]
    pub const RECORD_COPIES: [usize; 2] = [0x7800_0000, 0x7800_1000];
}

pub use consts::*;

/// Bytes of each copy of the trusted record's region (the record itself is 100 bytes).
#[cfg_attr(not(feature = "signed-blobs"), allow(dead_code))]
pub const RECORD_BYTES: usize = 4096;

/// Scratch and hidden state live in one static arena of this many f32, sized for the
/// paper-size configs (CAP K=4 at E=768 needs the most): two scratches (the rounds' and the
/// step's), two hidden states (the controller's and the step's copy) and a step's input,
/// 2 x 26,688 + 2 x 2,048 + 3,072 = 60,544 for CAP K=4.
#[cfg(not(feature = "signed-blobs"))]
pub const ARENA_F32: usize = 60 * 1024;
/// With model updates (`signed-blobs`, firmware/src/update.rs) a second set of the controller's
/// hidden state, the step's and its input, the one a new model starts in while the old one's
/// is still referenced (and the golden trace runs in): 60,544 + 2 x 2,048 + 3,072 = 67,712
/// for CAP K=4.
#[cfg(feature = "signed-blobs")]
pub const ARENA_F32: usize = 68 * 1024;

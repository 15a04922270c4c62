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
}

pub use consts::*;

/// Scratch and hidden state live in one static arena of this many f32, sized for the
/// paper-size configs (CAP K=4 at E=768 needs the most): two scratches (the rounds' and the
/// step's), two hidden states (the controller's and the step's copy) and a step's input,
/// 2 x 26,688 + 2 x 2,048 + 3,072 = 60,544 for CAP K=4.
pub const ARENA_F32: usize = 60 * 1024;

//! The CMSDK APB UART (ARM DDI 0479, "Cortex-M System Design Kit"), as both boards have it.
//! Registers: DATA 0x00, STATE 0x04 (bit 0 TX full, bit 1 RX full), CTRL 0x08 (bit 0 TX
//! enable, bit 1 RX enable, bit 3 RX interrupt enable), INTSTATUS/INTCLEAR 0x0C, BAUDDIV 0x10.
//! The receive buffer is one byte deep: the host's bytes wait in QEMU's chardev until it is
//! read, so nothing is lost while the firmware is busy.

use core::ptr::{read_volatile, write_volatile};

const DATA: usize = 0x00;
const STATE: usize = 0x04;
const CTRL: usize = 0x08;
const INTCLEAR: usize = 0x0C;
const BAUDDIV: usize = 0x10;

const TX_FULL: u32 = 1 << 0;
const RX_FULL: u32 = 1 << 1;
const TX_EN: u32 = 1 << 0;
const RX_EN: u32 = 1 << 1;
const RX_INT_EN: u32 = 1 << 3;
const RX_INT: u32 = 1 << 1;

/// One UART at a fixed base address.
#[derive(Clone, Copy)]
pub struct Uart {
    base: usize,
}

impl Uart {
    /// # Safety
    /// `base` must be the base address of a CMSDK APB UART on this board.
    pub const unsafe fn at(base: usize) -> Self {
        Uart { base }
    }

    fn read(&self, reg: usize) -> u32 {
        // SAFETY: `base` is a CMSDK UART (see `at`); its registers are 32-bit and side
        // effects of reading DATA are what the caller asks for.
        unsafe { read_volatile((self.base + reg) as *const u32) }
    }

    fn write(&self, reg: usize, value: u32) {
        // SAFETY: as in `read`; these registers take any 32-bit value.
        unsafe { write_volatile((self.base + reg) as *mut u32, value) }
    }

    /// Enables both directions at 115200 baud (QEMU ignores the rate but wants a valid
    /// divider), with or without the receive interrupt.
    pub fn enable(&self, core_hz: u32, rx_interrupt: bool) {
        self.write(BAUDDIV, (core_hz / 115_200).max(16));
        let irq = if rx_interrupt { RX_INT_EN } else { 0 };
        self.write(CTRL, TX_EN | RX_EN | irq);
    }

    pub fn set_rx_interrupt(&self, on: bool) {
        let ctrl = self.read(CTRL);
        self.write(
            CTRL,
            if on {
                ctrl | RX_INT_EN
            } else {
                ctrl & !RX_INT_EN
            },
        );
    }

    /// The received byte, if one is waiting.
    pub fn try_read(&self) -> Option<u8> {
        if self.read(STATE) & RX_FULL == 0 {
            return None;
        }
        let b = self.read(DATA) as u8;
        self.write(INTCLEAR, RX_INT);
        Some(b)
    }

    pub fn clear_rx_interrupt(&self) {
        self.write(INTCLEAR, RX_INT);
    }

    pub fn write_all(&self, bytes: &[u8]) {
        for &b in bytes {
            while self.read(STATE) & TX_FULL != 0 {}
            self.write(DATA, u32::from(b));
        }
    }
}

//! The UART transport: the link UART's receive interrupt moves each byte into a queue; a
//! round's `fill` moves the queue into one contiguous buffer that `Controller::poll` reads
//! from. When the queue is full the interrupt is switched off and the byte stays in the UART,
//! so the host is held back instead of bytes being lost.

use core::cell::RefCell;

use cortex_m::interrupt::{self, Mutex};
use firmware_bridge::wire::MAX_FRAME;
use heapless::Deque;

use crate::board;
use crate::transport::Transport;
use crate::uart::Uart;

const QUEUE: usize = 4096;

static QUEUE_RX: Mutex<RefCell<Deque<u8, QUEUE>>> = Mutex::new(RefCell::new(Deque::new()));

// SAFETY: `board::LINK_UART` is UART0 of this board (board.rs).
const LINK: Uart = unsafe { Uart::at(board::LINK_UART) };

/// The link UART's receive interrupt (and any other unexpected interrupt) lands here.
pub fn on_interrupt() {
    interrupt::free(|cs| {
        let mut q = QUEUE_RX.borrow(cs).borrow_mut();
        while !q.is_full() {
            match LINK.try_read() {
                Some(b) => {
                    let _ = q.push_back(b);
                }
                None => return,
            }
        }
        LINK.set_rx_interrupt(false);
    });
    LINK.clear_rx_interrupt();
}

/// UART0 as the link: received bytes not yet consumed, in order.
pub struct UartLink {
    buf: [u8; 2 * MAX_FRAME],
    len: usize,
}

impl UartLink {
    /// Enables UART0 with its receive interrupt (unmasked in main.rs).
    pub fn enable() -> Self {
        LINK.enable(board::CORE_HZ, true);
        UartLink {
            buf: [0; 2 * MAX_FRAME],
            len: 0,
        }
    }
}

impl Transport for UartLink {
    /// Moves what the interrupt queued into the buffer.
    fn fill(&mut self, _ms: u32) {
        // A byte that arrived while the queue was full waits in the UART with its interrupt
        // already cleared: no interrupt will come for it, so it is read here.
        on_interrupt();
        interrupt::free(|cs| {
            let mut q = QUEUE_RX.borrow(cs).borrow_mut();
            let room = self.buf.len() - self.len;
            for slot in self.buf[self.len..].iter_mut().take(room.min(q.len())) {
                if let Some(b) = q.pop_front() {
                    *slot = b;
                    self.len += 1;
                }
            }
            if !q.is_full() {
                LINK.set_rx_interrupt(true);
            }
        });
    }

    fn pending(&self) -> &[u8] {
        &self.buf[..self.len]
    }

    fn consume(&mut self, n: usize) {
        let n = n.min(self.len);
        self.buf.copy_within(n..self.len, 0);
        self.len -= n;
    }

    fn write(&mut self, bytes: &[u8]) {
        LINK.write_all(bytes);
    }
}

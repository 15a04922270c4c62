//! Section sizes from the linker's symbols (cortex-m-rt's link.x), printed at boot.

extern "C" {
    static __stext: u8;
    static __etext: u8;
    static __srodata: u8;
    static __erodata: u8;
    static __sdata: u8;
    static __edata: u8;
    static __sbss: u8;
    static __ebss: u8;
}

pub struct Sections {
    pub text: usize,
    pub rodata: usize,
    pub data: usize,
    pub bss: usize,
}

fn span(start: *const u8, end: *const u8) -> usize {
    (end as usize).saturating_sub(start as usize)
}

pub fn sections() -> Sections {
    use core::ptr::addr_of;
    Sections {
        text: span(addr_of!(__stext), addr_of!(__etext)),
        rodata: span(addr_of!(__srodata), addr_of!(__erodata)),
        data: span(addr_of!(__sdata), addr_of!(__edata)),
        bss: span(addr_of!(__sbss), addr_of!(__ebss)),
    }
}

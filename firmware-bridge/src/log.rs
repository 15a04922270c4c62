//! The crate's one logging shim, in the manner of embassy's `fmt.rs`: with the `defmt` feature
//! the macros forward to defmt, without it they compile to nothing (their arguments are still
//! type-checked, so a log line cannot rot). Arguments must be plain values both sides format:
//! integers, floats, `&str`.

/// One log line at `$level` (a defmt macro's name), or nothing without defmt.
macro_rules! log_at {
    ($level:ident, $($t:tt)*) => {{
        #[cfg(feature = "defmt")]
        ::defmt::$level!($($t)*);
        #[cfg(not(feature = "defmt"))]
        discard!($($t)*);
    }};
}

macro_rules! debug {
    ($($t:tt)*) => { log_at!(debug, $($t)*) };
}

macro_rules! info {
    ($($t:tt)*) => { log_at!(info, $($t)*) };
}

macro_rules! warn {
    ($($t:tt)*) => { log_at!(warn, $($t)*) };
}

/// Evaluates nothing at run time but keeps the arguments borrowed, so unused-variable lints
/// behave the same with and without defmt.
macro_rules! discard {
    ($fmt:literal $(, $arg:expr)* $(,)?) => {{
        $( let _ = &$arg; )*
    }};
}

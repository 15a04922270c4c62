//! The `policy-tools` subcommands, one module each, named for it: its clap arguments and a
//! `run` that does the command and prints what it did. The work itself lives in the library
//! modules they call (`quantize`, `verify`, `inspect`, `bench`, `extract`, `vit`, `maps`, `hil`).

pub mod bench;
pub mod bench_vit;
pub mod extract;
pub mod hil;
pub mod inspect;
pub mod maps;
pub mod quantize;
pub mod verify;

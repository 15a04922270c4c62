//! `policy-tools listen`: open a serial port (a board on a cable, QEMU's pty) through
//! host-transport's `Serial`, the code `hil --link serial` takes, and print the controller's
//! uplinks for a while: whether anything on the other end speaks the link, before a session.
//! Exit 0: at least one uplink decoded; 1: none did; 2: bad input (no such device, a rate
//! the port refuses) or the device gone while listening.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Args;
use firmware_bridge::host::UplinkReader;
use firmware_bridge::wire::Uplink;
use host_transport::{Serial, Transport};

use crate::error::ToolError;

#[derive(Args, Debug)]
pub struct ListenArgs {
    /// The serial device: /dev/ttyACM0, /dev/ttyUSB0, a QEMU `-serial pty`'s /dev/pts/N.
    #[arg(long)]
    pub port: PathBuf,
    /// The line's rate (the firmware's UART runs at 921600).
    #[arg(long, default_value_t = hil::SERIAL_BAUD)]
    pub baud: u32,
    /// How long to listen, in seconds.
    #[arg(long, default_value_t = 3)]
    pub seconds: u64,
    /// Print every uplink, not only the first of each kind and the counts.
    #[arg(long)]
    pub all: bool,
}

/// Returns whether an uplink decoded.
pub fn run(a: &ListenArgs) -> Result<bool, ToolError> {
    let mut port = Serial::open(&a.port, a.baud, Duration::from_secs(1))?;
    println!("listening on {} for {} s", port.name(), a.seconds);
    let mut reader = UplinkReader::new();
    let mut buf = [0u8; 4096];
    let (mut commands, mut statuses, mut faults, mut bad) = (0usize, 0usize, 0usize, 0usize);
    // An authenticated controller keyed at boot announces its boot counter (issue 26).
    let mut challenges = 0usize;
    // And a controller taking a model update reports each stage (wire schema 8).
    let mut updates = 0usize;
    let deadline = Instant::now() + Duration::from_secs(a.seconds);
    while let Some(left) = deadline.checked_duration_since(Instant::now()) {
        let n = port.read_timeout(&mut buf, left.min(Duration::from_millis(100)))?;
        for packet in reader.read(&buf[..n]) {
            let Ok((seq, m)) = packet else {
                bad += 1;
                continue;
            };
            let seen = match m {
                Uplink::Command(_) => &mut commands,
                Uplink::Status(_) => &mut statuses,
                Uplink::Fault(_) => &mut faults,
                Uplink::Challenge(_) => &mut challenges,
                Uplink::Update(_) => &mut updates,
            };
            *seen += 1;
            if a.all || *seen == 1 {
                println!("uplink {seq}: {m:?}");
            }
        }
    }
    println!(
        "{statuses} statuses, {commands} commands, {faults} faults, {bad} packets that did not decode"
    );
    Ok(statuses + commands + faults + challenges + updates > 0)
}

//! The host end of the link lives in firmware-bridge, next to the controller code it must
//! agree with: use `firmware_bridge::host` (`LinkHost`, `UplinkReader`, `BridgeLog`). This
//! module re-exports it for existing callers; `?` turns its errors into a
//! [`ToolError`](crate::error::ToolError) (`Link`, `LinkRefused`).

pub use firmware_bridge::host::{BridgeLog, LinkHost, UplinkReader};

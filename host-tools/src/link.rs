//! The host end of the link lives in firmware-bridge, next to the controller code it must
//! agree with: use `firmware_bridge::host` (`LinkHost`, `UplinkReader`, `BridgeLog`). This
//! module re-exports it for existing callers and lets `?` turn its errors into a [`ToolError`].

pub use firmware_bridge::host::{BridgeLog, LinkHost, UplinkReader};

use firmware_bridge::link::LinkError;
use firmware_bridge::wire::WireError;

use crate::error::ToolError;

impl From<WireError> for ToolError {
    fn from(e: WireError) -> Self {
        ToolError::Usage(format!("link encoding: {e}"))
    }
}

impl From<LinkError> for ToolError {
    fn from(e: LinkError) -> Self {
        ToolError::Usage(format!("link: {e}"))
    }
}

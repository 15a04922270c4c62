//! What the firmware prints on its semihosting console at boot.

use serde_json::{json, Value};

/// The footprint line the firmware prints at boot (`footprint key=value ...`).
pub fn footprint(console: &str) -> Value {
    let mut m = serde_json::Map::new();
    if let Some(line) = console.lines().find(|l| l.starts_with("footprint ")) {
        for kv in line.split_whitespace().skip(1) {
            if let Some((k, v)) = kv.split_once('=') {
                if let Ok(n) = v.parse::<u64>() {
                    m.insert(k.to_string(), json!(n));
                }
            }
        }
    }
    Value::Object(m)
}

/// The firmware's boot report on the semihosting console.
pub fn is_boot_line(l: &str) -> bool {
    [
        "navpolicy firmware",
        "blob",
        "footprint",
        "ready",
        "link",
        "signature",
        "panic",
        "hard fault",
        "firmware error",
    ]
    .iter()
    .any(|p| l.starts_with(p))
}

//! CPU time of this process, for benchmarks on a shared machine: waiting for a core is not
//! work, so CPU time is the fairer measure there than wall time.

/// User + system CPU time of this process in seconds, from Linux `/proc/self/stat` (fields 14
/// and 15, in clock ticks of 1/100 s); `None` where that file cannot be read.
pub fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // The command name (field 2) may hold spaces; the fields after it are counted from its `)`.
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

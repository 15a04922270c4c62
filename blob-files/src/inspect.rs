//! `policy-tools inspect`: what a blob holds, and what it needs on the controller.

use std::fmt::Write;

use firmware_bridge::ModelId;
use policy_core::blob::TensorId;
use policy_core::{Model, Projector};

/// A tensor's full name, with its GRU layer where it has one.
pub fn tensor_name(id: TensorId) -> String {
    match id.gru_layer() {
        Some(l) => id.name().replacen("gru.", &format!("gru.l{l}."), 1),
        None => id.name().to_string(),
    }
}

pub fn projector_summary(p: &Projector) -> String {
    p.to_string()
}

/// The human-readable report.
pub fn report(model: &Model<'_>) -> String {
    let c = model.config();
    let req = model.requirements();
    let mut s = String::new();
    let _ = writeln!(s, "projector      {}", projector_summary(&c.projector));
    let _ = writeln!(s, "tokens x embed {} x {}", c.tokens, c.embed_dim);
    let _ = writeln!(
        s,
        "gru input      visual {} + odometry {} + action {} + goal {} = {}",
        c.visual_dim,
        c.odom_dim,
        c.action_embed_dim,
        c.goal_dim,
        c.gru_input()
    );
    let _ = writeln!(
        s,
        "gru            {} layers, H = {}",
        c.num_layers, c.hidden_size
    );
    let _ = writeln!(
        s,
        "heads          policy {} actions, aux 2, value {}",
        c.num_actions,
        if c.has_value_head { "yes" } else { "no" }
    );
    let _ = writeln!(
        s,
        "activation     {:?}, reset radius {} m",
        c.activation, c.reset_radius
    );
    let _ = writeln!(
        s,
        "checksum       {:#010x} (CRC-32, verified)",
        model.checksum()
    );
    // What identifies the model (the Hello carries it): the CRC only catches corruption.
    let _ = writeln!(
        s,
        "identity       {} (SHA-256 of the blob)",
        ModelId::of_model(model)
    );
    let _ = writeln!(s, "flash bytes    {}", model.blob_size());
    let _ = writeln!(
        s,
        "ram bytes      {} (scratch {} f32 + hidden {} f32)",
        req.ram_bytes(),
        req.scratch_f32,
        req.hidden_f32
    );
    let _ = writeln!(
        s,
        "actions        {}",
        (0..c.num_actions)
            .filter_map(|a| model.action_velocity(a))
            .map(|(v, w)| format!("({v},{w})"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    let _ = writeln!(
        s,
        "\n{:<22} {:>5} {:>8} {:>8} {:>12}",
        "tensor", "dtype", "rows", "cols", "bytes"
    );
    let _ = writeln!(s, "format version {}", model.format_version());
    for t in model.tensor_table().as_slice() {
        let _ = writeln!(
            s,
            "{:<22} {:>5} {:>8} {:>8} {:>12}",
            tensor_name(t.id),
            t.dtype.name(),
            t.rows,
            t.cols,
            t.bytes()
        );
    }
    s
}

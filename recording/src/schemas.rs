//! The channels of a recording and their JSON Schemas (message encoding `json`, schema
//! encoding `jsonschema`): Foxglove's well-known schemas where one fits (its panels draw them
//! without configuration), navpolicy's own for the rest.

use serde_json::{json, Value};

/// Every channel a recording has, in the order they are created: (topic, schema name,
/// what it holds). The README's "Recordings" section lists the same set.
pub const TOPICS: &[(&str, &str, &str)] = &[
    ("/session", "navpolicy.Session", "what ran: source, blob, model id, seed"),
    (
        "/episode",
        "navpolicy.Episode",
        "an episode's start: map, start and goal poses, the polar goal sent (replay's reset)",
    ),
    ("/goal", "foxglove.PoseInFrame", "the goal in the map frame"),
    (
        "/scan",
        "foxglove.LaserScan",
        "each lidar scan, every beam (lidar agents), frame base_link",
    ),
    (
        "/lidar_summary",
        "navpolicy.LidarSummary",
        "the supervisor's sector minima sent with each scan",
    ),
    (
        "/odometry",
        "navpolicy.Odometry",
        "each odometry reading sent (seq, pose, velocities)",
    ),
    ("/odom", "foxglove.PoseInFrame", "the same reading's pose, frame odom"),
    (
        "/tf",
        "foxglove.FrameTransform",
        "map -> base_link (the true pose) every physics tick, map -> odom at each start",
    ),
    (
        "/camera",
        "foxglove.RawImage",
        "each camera frame captured for the ViT (the RGB path), rgb8, frame camera",
    ),
    (
        "/observation",
        "navpolicy.Observation",
        "each observation sent: frame id, kind, summary (scan range stats / features' mean, std, norm)",
    ),
    (
        "/decision",
        "navpolicy.Decision",
        "each policy step: action, logits, top-2 margin, hidden-state norm, its odometry and scan",
    ),
    (
        "/command",
        "navpolicy.Command",
        "each physics tick: the policy's raw command and the supervised one the wheels got, faults",
    ),
    ("/fault", "navpolicy.Fault", "each fault the controller raised"),
    (
        "/status",
        "navpolicy.Status",
        "the controller's status uplink: mode, faults, link counters",
    ),
    (
        "/stages",
        "navpolicy.Stages",
        "per episode: the host's stage latencies (n, p50, p99, max ms)",
    ),
    (
        "/episode_result",
        "navpolicy.EpisodeResult",
        "an episode's end: success, steps, time, SPL, SCT (sim's JSON)",
    ),
];

fn time() -> Value {
    json!({"type": "object", "title": "time", "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}})
}

fn vector3() -> Value {
    json!({"title": "foxglove.Vector3", "type": "object", "properties": {
        "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}})
}

fn quaternion() -> Value {
    json!({"title": "foxglove.Quaternion", "type": "object", "properties": {
        "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"},
        "w": {"type": "number"}}})
}

fn pose() -> Value {
    json!({"title": "foxglove.Pose", "type": "object", "properties": {
        "position": vector3(), "orientation": quaternion()}})
}

fn numbers() -> Value {
    json!({"type": "array", "items": {"type": "number"}})
}

fn odometry() -> Value {
    json!({"type": "object", "properties": {
        "seq": {"type": "integer"}, "x": {"type": "number"}, "y": {"type": "number"},
        "theta": {"type": "number"}, "v": {"type": "number"}, "w": {"type": "number"}}})
}

/// An object schema titled `title` with these properties.
fn object(title: &str, fields: &[(&str, Value)]) -> Value {
    let props: serde_json::Map<String, Value> = fields
        .iter()
        .map(|(k, v)| ((*k).to_string(), v.clone()))
        .collect();
    json!({"title": title, "type": "object", "properties": props})
}

/// The JSON Schema of `name` (one of [`TOPICS`]' schema names).
pub fn schema(name: &str) -> Value {
    let int = || json!({"type": "integer"});
    let num = || json!({"type": "number"});
    let text = || json!({"type": "string"});
    let any = || json!({});
    match name {
        "foxglove.LaserScan" => object(
            name,
            &[
                ("timestamp", time()),
                ("frame_id", text()),
                ("pose", pose()),
                ("start_angle", num()),
                ("end_angle", num()),
                ("ranges", numbers()),
                ("intensities", numbers()),
            ],
        ),
        "foxglove.RawImage" => object(
            name,
            &[
                ("timestamp", time()),
                ("frame_id", text()),
                ("width", int()),
                ("height", int()),
                ("encoding", text()),
                ("step", int()),
                (
                    "data",
                    json!({"type": "string", "contentEncoding": "base64"}),
                ),
                ("episode", int()),
                ("frame", int()),
            ],
        ),
        "foxglove.PoseInFrame" => object(
            name,
            &[
                ("timestamp", time()),
                ("frame_id", text()),
                ("pose", pose()),
            ],
        ),
        "foxglove.FrameTransform" => object(
            name,
            &[
                ("timestamp", time()),
                ("parent_frame_id", text()),
                ("child_frame_id", text()),
                ("translation", vector3()),
                ("rotation", quaternion()),
            ],
        ),
        "navpolicy.Odometry" => {
            let mut o = odometry();
            o["title"] = json!(name);
            o
        }
        "navpolicy.Decision" => object(
            name,
            &[
                ("episode", int()),
                ("index", int()),
                ("frame", int()),
                ("age_ms", num()),
                ("action", int()),
                ("velocity", numbers()),
                ("logits", numbers()),
                ("margin", num()),
                ("hidden_norm", num()),
                ("value", num()),
                ("reset", json!({"type": "boolean"})),
                ("odometry", odometry()),
                (
                    "input_mm",
                    json!({"type": "array", "items": {"type": "integer"}}),
                ),
            ],
        ),
        "navpolicy.Command" => object(
            name,
            &[
                ("episode", int()),
                ("frame", int()),
                ("action", int()),
                ("raw", numbers()),
                ("supervised", numbers()),
                ("faults", int()),
            ],
        ),
        "navpolicy.Episode" => object(
            name,
            &[
                ("episode", int()),
                ("map", text()),
                ("start", numbers()),
                ("goal", numbers()),
                ("goal_r", num()),
                ("goal_phi", num()),
            ],
        ),
        "navpolicy.Observation" => object(
            name,
            &[
                ("episode", int()),
                ("frame", int()),
                ("kind", text()),
                ("values", int()),
                ("min", num()),
                ("mean", num()),
                ("max", num()),
                ("std", num()),
                ("norm", num()),
            ],
        ),
        "navpolicy.LidarSummary" => object(
            name,
            &[
                ("episode", int()),
                (
                    "sectors_mm",
                    json!({"type": "array", "items": {"type": "integer"}}),
                ),
            ],
        ),
        "navpolicy.Stages" => object(
            name,
            &[
                ("episode", int()),
                ("commands", int()),
                ("statuses", int()),
                ("faults", int()),
                (
                    "stages",
                    json!({"type": "array", "items": object("stage", &[
                    ("name", text()), ("n", int()), ("p50_ms", num()), ("p99_ms", num()),
                    ("max_ms", num())])}),
                ),
            ],
        ),
        // The wire's own serde shapes (firmware-bridge's `FaultCode`, `Status`, sim's
        // `EpisodeResult`), each under the episode it came in.
        "navpolicy.Fault" => object(name, &[("episode", int()), ("fault", any())]),
        "navpolicy.Status" => object(name, &[("episode", int()), ("status", any())]),
        "navpolicy.EpisodeResult" => object(name, &[("episode", int()), ("result", any())]),
        "navpolicy.Session" => object(
            name,
            &[
                ("source", text()),
                ("blob", text()),
                ("model_id", text()),
                ("projector", text()),
                ("beams", int()),
                ("seed", int()),
                ("episodes", int()),
            ],
        ),
        _ => json!({"title": name, "type": "object"}),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every channel's schema is a real one: titled with its name, with properties (not the
    /// bare object an unknown name gets).
    #[test]
    fn every_topic_has_a_schema_of_its_own() {
        for (topic, name, _) in TOPICS {
            let s = schema(name);
            assert_eq!(s["title"], *name, "{topic}");
            assert!(
                s["properties"].as_object().is_some_and(|p| !p.is_empty()),
                "{topic}: {s}"
            );
        }
        let mut topics: Vec<&str> = TOPICS.iter().map(|t| t.0).collect();
        topics.sort_unstable();
        topics.dedup();
        assert_eq!(topics.len(), TOPICS.len(), "a topic twice");
    }
}

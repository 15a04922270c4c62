//! `policy-tools replay`: a recording's decisions re-run through policy-core. Every
//! `/episode` message starts an episode (hidden state zero) from the polar goal the host
//! sent; every `/decision` steps on the scan and the odometry reading it names, in the order
//! recorded, and its action is compared with the one recorded. In-process recordings agree
//! on every decision (the controller runs the same policy-core); a firmware recording's
//! decisions are the target's own arithmetic.

use std::path::Path;

use firmware_bridge::ModelId;
use policy_core::{Episode, Features, Model, Odometry, PolarGoal};
use serde_json::Value;

use crate::error::RecordingError;
use crate::whole::{cut_short, read_whole};

/// What a replay found.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Replay {
    /// The recording's `/session` source.
    pub source: String,
    pub episodes: usize,
    pub decisions: usize,
    pub agreed: usize,
    /// The first decision that disagreed: (episode, decision index, recorded, replayed).
    pub first_disagreement: Option<(u64, u64, usize, usize)>,
    /// The largest |recorded - replayed| logit over all decisions.
    pub max_logit_diff: f32,
}

impl Replay {
    /// Agreement in percent (100 with no decisions).
    pub fn agreement(&self) -> f64 {
        if self.decisions == 0 {
            100.0
        } else {
            100.0 * self.agreed as f64 / self.decisions as f64
        }
    }
}

fn field<'v>(
    path: &Path,
    topic: &str,
    sequence: u32,
    v: &'v Value,
    name: &str,
) -> Result<&'v Value, RecordingError> {
    v.get(name)
        .filter(|x| !x.is_null())
        .ok_or_else(|| RecordingError::Message {
            path: path.to_path_buf(),
            topic: topic.to_string(),
            sequence,
            message: format!("no `{name}`"),
        })
}

fn f32_of(v: &Value) -> Option<f32> {
    v.as_f64().map(|x| x as f32)
}

/// Replays the recording at `path` through `model`.
pub fn replay(path: &Path, model: &Model<'_>) -> Result<Replay, RecordingError> {
    let bytes = read_whole(path)?;
    let cut = |message: String| cut_short(path, message);
    let stream = mcap::MessageStream::new(&bytes).map_err(|e| cut(e.to_string()))?;
    let req = model.requirements();
    let mut scratch = vec![0f32; req.scratch_f32];
    let mut hidden = vec![0f32; req.hidden_f32];
    let mut episode =
        Episode::new(model.config(), &mut hidden).map_err(|e| RecordingError::NotNavpolicy {
            path: path.to_path_buf(),
            message: format!("the blob's episode: {e:?}"),
        })?;
    let mut r = Replay::default();
    let mut session = false;
    let mut started = false;
    let mut current = 0u64;
    for m in stream {
        let m = m.map_err(|e| cut(e.to_string()))?;
        let topic = m.channel.topic.as_str();
        let seq = m.sequence;
        let bad = |message: String| RecordingError::Message {
            path: path.to_path_buf(),
            topic: topic.to_string(),
            sequence: seq,
            message,
        };
        if !matches!(topic, "/session" | "/episode" | "/decision") {
            continue;
        }
        let v: Value = serde_json::from_slice(&m.data).map_err(|e| bad(e.to_string()))?;
        match topic {
            "/session" => {
                let recorded = field(path, topic, seq, &v, "model_id")?
                    .as_str()
                    .unwrap_or_default();
                let given = ModelId::of_model(model).to_string();
                if recorded != given {
                    return Err(RecordingError::WrongBlob {
                        path: path.to_path_buf(),
                        recorded: recorded.to_string(),
                        given,
                    });
                }
                r.source = v["source"].as_str().unwrap_or_default().to_string();
                session = true;
            }
            "/episode" if v["goal_r"].is_null() => {
                // A firmware-in-the-loop episode: the goal went out from hil, unrecorded, and
                // so did its decisions.
                r.episodes += 1;
                started = false;
            }
            "/episode" => {
                let goal = PolarGoal {
                    r: f32_of(field(path, topic, seq, &v, "goal_r")?)
                        .ok_or_else(|| bad("goal_r is not a number".into()))?,
                    phi: f32_of(field(path, topic, seq, &v, "goal_phi")?)
                        .ok_or_else(|| bad("goal_phi is not a number".into()))?,
                };
                episode
                    .start(goal)
                    .map_err(|e| bad(format!("goal: {e:?}")))?;
                current = v["episode"].as_u64().unwrap_or_default();
                r.episodes += 1;
                started = true;
            }
            _ => {
                if !session || !started {
                    return Err(bad(
                        "a decision before the session and its episode's goal".into()
                    ));
                }
                let input: Vec<f32> = field(path, topic, seq, &v, "input_mm")?
                    .as_array()
                    .map(|a| {
                        a.iter()
                            .filter_map(Value::as_u64)
                            .map(|mm| mm as f32 / 1000.0)
                            .collect()
                    })
                    .unwrap_or_default();
                if input.is_empty() {
                    return Err(bad(
                        "no scan recorded with the decision (a feature agent's frames are not recorded)"
                            .into(),
                    ));
                }
                let o = field(path, topic, seq, &v, "odometry")?;
                let num = |k: &str| f32_of(&o[k]).ok_or_else(|| bad(format!("odometry.{k}")));
                let odom = Odometry {
                    x: num("x")?,
                    y: num("y")?,
                    theta: num("theta")?,
                    v: num("v")?,
                    w: num("w")?,
                };
                let out = model
                    .step(&mut scratch, &mut episode, Features::F32(&input), &odom)
                    .map_err(|e| bad(format!("policy-core refused the step: {e:?}")))?;
                let recorded = field(path, topic, seq, &v, "action")?
                    .as_u64()
                    .ok_or_else(|| bad("action is not an integer".into()))?
                    as usize;
                r.decisions += 1;
                if recorded == out.action {
                    r.agreed += 1;
                } else if r.first_disagreement.is_none() {
                    let index = v["index"].as_u64().unwrap_or_default();
                    r.first_disagreement = Some((current, index, recorded, out.action));
                }
                if let Some(logits) = v["logits"].as_array() {
                    for (a, b) in logits.iter().filter_map(f32_of).zip(out.logits()) {
                        r.max_logit_diff = r.max_logit_diff.max((a - b).abs());
                    }
                }
            }
        }
    }
    if !session {
        return Err(RecordingError::NotNavpolicy {
            path: path.to_path_buf(),
            message: "no /session message".into(),
        });
    }
    Ok(r)
}

//! `--names MAP.toml`: how a trainer's tensor names map onto the checkpoint contract
//! (weights/README.md, section 2). Exact names win over prefix rules, the longest matching
//! prefix wins among those, and a name no rule matches is kept as it is, so a checkpoint that
//! already uses some contract names needs rules only for the others.
//!
//! ```toml
//! ignore = ["aux_loss."]                           # trainer names (prefixes) to leave out
//! no_action_row_first = ["action_embedding.weight"] # row 0 is "no previous action"
//! [exact]
//! "net.prev_action_embedding.weight" = "action_embedding.weight"
//! [prefix]
//! "net.state_encoder.rnn." = "memory."
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

use crate::error::{ImportError, NameMapError};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MapFile {
    #[serde(default)]
    ignore: Vec<String>,
    #[serde(default)]
    no_action_row_first: Vec<String>,
    #[serde(default)]
    exact: BTreeMap<String, String>,
    #[serde(default)]
    prefix: BTreeMap<String, String>,
}

/// A trainer's names onto the contract's.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct NameMap {
    exact: BTreeMap<String, String>,
    /// Longest trainer prefix first.
    prefix: Vec<(String, String)>,
    ignore: Vec<String>,
    /// Contract names of tensors whose first row the trainer uses for "no previous action",
    /// which the contract keeps last (habitat-baselines embeds `prev_action + 1`).
    no_action_row_first: Vec<String>,
}

/// What the map does with one trainer name.
#[derive(Clone, Debug, PartialEq)]
pub enum Rename {
    /// Under this contract name (the same name when no rule matched).
    To(String),
    /// Left out by an `ignore` prefix.
    Ignored,
}

impl NameMap {
    pub fn load(path: &Path) -> Result<Self, ImportError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| host_files::FileError::input("name map", path, e))?;
        Ok(Self::parse(&text, path)?)
    }

    pub fn parse(text: &str, path: &Path) -> Result<Self, NameMapError> {
        let file: MapFile = toml::from_str(text).map_err(|e| NameMapError::Syntax {
            path: path.to_path_buf(),
            line: e.span().map_or(1, |s| {
                text[..s.start.min(text.len())].lines().count().max(1)
            }),
            message: e.message().to_string(),
        })?;
        if file.prefix.keys().any(String::is_empty) {
            return Err(NameMapError::EmptyPrefix {
                path: path.to_path_buf(),
            });
        }
        let mut prefix: Vec<(String, String)> = file.prefix.into_iter().collect();
        prefix.sort_by(|a, b| b.0.len().cmp(&a.0.len()).then_with(|| a.0.cmp(&b.0)));
        Ok(NameMap {
            exact: file.exact,
            prefix,
            ignore: file.ignore,
            no_action_row_first: file.no_action_row_first,
        })
    }

    pub fn rename(&self, trainer: &str) -> Rename {
        if let Some(to) = self.exact.get(trainer) {
            return Rename::To(to.clone());
        }
        if self.ignore.iter().any(|p| trainer.starts_with(p.as_str())) {
            return Rename::Ignored;
        }
        for (from, to) in &self.prefix {
            if let Some(rest) = trainer.strip_prefix(from.as_str()) {
                return Rename::To(format!("{to}{rest}"));
            }
        }
        Rename::To(trainer.to_string())
    }

    /// Whether the contract tensor `name` arrives with its "no previous action" row first.
    pub fn no_action_row_first(&self, name: &str) -> bool {
        self.no_action_row_first.iter().any(|n| n == name)
    }
}

/// Levenshtein distance in bytes: how far a trainer's name is from a contract name.
pub fn edit_distance(a: &str, b: &str) -> usize {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    let mut cur = vec![0; b.len() + 1];
    for (i, &ca) in a.iter().enumerate() {
        cur[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let substitute = prev[j] + usize::from(ca != cb);
            cur[j + 1] = substitute.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[b.len()]
}

/// The candidate closest to a tensor `name` of `shape`: one of the same shape first, then the
/// nearest name.
pub fn closest<'a>(
    name: &str,
    shape: &[usize],
    candidates: impl IntoIterator<Item = (&'a str, &'a [usize])>,
) -> Option<(&'a str, &'a [usize])> {
    candidates
        .into_iter()
        .min_by_key(|(n, s)| (*s != shape, edit_distance(name, n), n.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(text: &str) -> NameMap {
        NameMap::parse(text, Path::new("m.toml")).unwrap()
    }

    #[test]
    fn exact_beats_ignore_beats_the_longest_prefix_and_the_rest_passes() {
        let m = map(r#"
            ignore = ["net.aux."]
            [exact]
            "net.aux.keep" = "aux_head.weight"
            [prefix]
            "net." = "x."
            "net.state_encoder.rnn." = "memory."
        "#);
        assert_eq!(
            m.rename("net.aux.keep"),
            Rename::To("aux_head.weight".into())
        );
        assert_eq!(m.rename("net.aux.drop"), Rename::Ignored);
        assert_eq!(
            m.rename("net.state_encoder.rnn.weight_hh_l1"),
            Rename::To("memory.weight_hh_l1".into())
        );
        assert_eq!(m.rename("net.other"), Rename::To("x.other".into()));
        assert_eq!(
            m.rename("policy_head.bias"),
            Rename::To("policy_head.bias".into())
        );
    }

    #[test]
    fn a_misspelt_table_and_an_empty_prefix_are_refused_with_the_file_named() {
        let e = NameMap::parse("[prefixes]\n\"a.\" = \"b.\"\n", Path::new("m.toml")).unwrap_err();
        let text = e.to_string();
        assert!(text.starts_with("m.toml: line 1: not a name map"), "{text}");
        assert!(text.contains("prefixes"), "{text}");
        let e = NameMap::parse("[prefix]\n\"\" = \"b.\"\n", Path::new("m.toml")).unwrap_err();
        assert!(matches!(e, NameMapError::EmptyPrefix { .. }), "{e}");
    }

    #[test]
    fn the_closest_candidate_has_the_same_shape_then_the_nearest_name() {
        let cands: Vec<(&str, &[usize])> = vec![
            ("goal_encoder.0.weight", &[16, 3]),
            ("odom_encoder.0.weight", &[16, 5]),
            ("goal_encoder.0.bias", &[16]),
        ];
        let got = closest("net.tgt_embeding.weight", &[16, 5], cands.iter().copied());
        assert_eq!(got.map(|c| c.0), Some("odom_encoder.0.weight"));
        let got = closest("net.goal.weight", &[7], cands.iter().copied());
        assert_eq!(got.map(|c| c.0), Some("goal_encoder.0.weight"));
        assert_eq!(edit_distance("kitten", "sitting"), 3);
        assert_eq!(edit_distance("", "abc"), 3);
    }
}

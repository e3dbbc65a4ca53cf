//! `--set KEY=VALUE` for any configuration that reads and writes as TOML: KEY a dotted path
//! into its tables (`scene.body`, `augment.palm_stretch`), VALUE a TOML value (a bare word is a
//! string, `{...}` a whole table). One implementation for the run configuration of `train` and
//! `ablation` and the synthetic distribution of `synth`.

use serde::Serialize;
use serde::de::DeserializeOwned;

/// The KEY of one `KEY=VALUE` (trimmed), as [`with_overrides`] reads it; `None` where there is
/// no `=`.
pub fn set_key(set: &str) -> Option<&str> {
    split_set(set).map(|(key, _)| key)
}

/// One `KEY=VALUE` as its trimmed KEY and its VALUE's text.
fn split_set(set: &str) -> Option<(&str, &str)> {
    set.split_once('=').map(|(key, text)| (key.trim(), text))
}

/// `config` with every `KEY=VALUE` of `sets` applied in order. A key the configuration does not
/// have, or a value of the wrong type, is an error naming the `--set` (the configuration's
/// tables deny unknown fields, so a misspelt key fails here).
pub fn with_overrides<T: Serialize + DeserializeOwned>(config: &T, sets: &[String]) -> Result<T, String> {
    let bad = |set: &str, m: &str| format!("--set {set}: {m}");
    let mut table =
        toml::Table::try_from(config).map_err(|e| format!("the configuration does not serialise: {e}"))?;
    for set in sets {
        let (key, text) = split_set(set).ok_or_else(|| bad(set, "expected KEY=VALUE"))?;
        let path: Vec<&str> = key.split('.').collect();
        if path.iter().any(|k| k.is_empty()) {
            return Err(bad(set, "empty key"));
        }
        let text = text.trim();
        let value = match toml::from_str::<toml::Table>(&format!("v = {text}")) {
            Ok(mut t) => t.remove("v").expect("parsed"),
            Err(_) => toml::Value::String(text.to_string()),
        };
        let (leaf, parents) = path.split_last().expect("not empty");
        let mut at = &mut table;
        for k in parents {
            let entry = at.entry(k.to_string()).or_insert_with(|| toml::Value::Table(Default::default()));
            at = entry.as_table_mut().ok_or_else(|| bad(set, &format!("{k} is not a table")))?;
        }
        at.insert(leaf.to_string(), value);
    }
    table.try_into().map_err(|e: toml::de::Error| format!("--set {}: {}", sets.join(" "), e.message()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::SynthConfig;

    #[test]
    fn sets_a_nested_value_and_refuses_unknown_keys() {
        let c = with_overrides(
            &SynthConfig::realistic(),
            &["scene.body=1.0".into(), "distance_mm=[400.0, 600.0]".into()],
        )
        .unwrap();
        assert_eq!(c.scene.body, 1.0);
        assert_eq!(c.distance_mm, [400.0, 600.0]);
        let e = with_overrides(&SynthConfig::default(), &["scene.bdy=1".into()]).unwrap_err();
        assert!(e.contains("--set scene.bdy=1") && e.contains("bdy"), "{e}");
        assert!(
            with_overrides(&SynthConfig::default(), &["scene".into()]).unwrap_err().contains("KEY=VALUE")
        );
    }
}

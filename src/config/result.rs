//! `result.toml`: one result schema for both models, everything a later subcommand (`deploy
//! --result`, `run --result`) or a reproduction needs from a tune.
//!
//! A result names its model, method and template, the gains with their names and units, the
//! loop period they were tuned for, the seed, the costs and margins, and the resolved config it
//! ran on, stored as TOML text. `config_hash` is the SHA-256 of that stored text, so a config
//! key added later with a default does not break an existing result. Files of an older schema
//! (before `schema = 2`) are recognised and refused with a message saying what to do.

use super::{Config, ConfigError, ModelKind, TemplateKind};
use crate::control::program::ProgramGains;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The schema this nxtbal writes and reads.
pub const RESULT_SCHEMA: u32 = 2;

/// One gain, named as the template's constant, with its unit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gain {
    /// The template's name for it (`K1`, `K_THETA`, ...).
    pub name: String,
    /// Its value.
    pub value: f64,
    /// Its unit (`V/rad`, `m/s^2 per rad`, ...).
    pub unit: String,
}

/// The result's gains of a program, named and with units from the template's table
/// ([`crate::control::program::TemplateKind::gains`]); the seed's unused KI too, when it has one.
pub fn gains_of(program: &ProgramGains) -> Vec<Gain> {
    let specs = program.kind().gains().iter();
    let mut gains: Vec<Gain> = specs
        .zip(program.values())
        .map(|(spec, value)| Gain {
            name: spec.name.into(),
            value,
            unit: spec.unit.into(),
        })
        .collect();
    if let Some((spec, value)) = program.unused() {
        gains.push(Gain {
            name: spec.name.into(),
            value,
            unit: spec.unit.into(),
        });
    }
    gains
}

/// The costs of the gains.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Costs {
    /// The cost function (`final-abs`, `quadratic`, ...).
    pub kind: String,
    /// The cost on the nominal run.
    pub nominal: f64,
    /// How the scenario costs combine (`mean`, `worst`), when there were scenarios.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aggregate: Option<String>,
    /// The aggregate cost over the scenarios.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub over_scenarios: Option<f64>,
    /// The largest cost over the scenarios.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub worst: Option<f64>,
    /// Scenarios in the set.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scenarios: Option<usize>,
    /// Scenarios in which the robot fell.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub falls: Option<usize>,
}

/// What the gains survive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Margins {
    /// The largest push on the pitch rate survived, deg/s.
    pub max_push_deg_s: f64,
    /// The worst gyro drift survived, counts/min.
    pub max_drift_counts_per_min: f64,
    /// The length of the margin runs, s.
    pub duration_s: f64,
    /// The largest output delay the gains hold the nominal robot with, ms (robot tunes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delay_margin_ms: Option<f64>,
    /// Power reversals per second on the nominal scenario (robot tunes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reversals_per_s: Option<f64>,
    /// The largest |power| on the nominal scenario, % (robot tunes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peak_power_pct: Option<f64>,
}

/// A tune result (`result.toml`), schema [`RESULT_SCHEMA`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TuneResult {
    /// The schema version ([`RESULT_SCHEMA`]).
    pub schema: u32,
    /// The nxtbal version that wrote it.
    pub nxtbal_version: String,
    /// When, UTC.
    pub created_utc: String,
    /// The model tuned on.
    pub model: ModelKind,
    /// The tuning method (`pso`, `lqr`, ...; `robust` says whether over scenarios).
    pub method: String,
    /// Whether the swarm minimised the cost over scenarios.
    #[serde(default)]
    pub robust: bool,
    /// The template the gains are for.
    pub template: TemplateKind,
    /// The loop period the gains were tuned for, ms (`deploy.loop_period_ms` of the config).
    pub loop_period_ms: u32,
    /// Seed of the optimiser (and of the scenarios).
    pub seed: u64,
    /// Cost evaluations.
    pub evaluations: u64,
    /// Wall-clock time, s.
    pub wall_s: f64,
    /// SHA-256 of `config`, the stored text.
    pub config_hash: String,
    /// The gains, in the template's order.
    pub gains: Vec<Gain>,
    /// The costs.
    pub cost: Costs,
    /// The margins (robot tunes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub margins: Option<Margins>,
    /// What the method recorded about itself (the swarm's parameters, PID gains, ...).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub method_details: Option<toml::Table>,
    /// The gains and a baseline on held-out scenarios, when a tune checked them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held_out: Option<toml::Table>,
    /// The resolved config the tune ran on, as TOML text.
    pub config: String,
}

/// SHA-256 of `text`, in hex.
pub fn sha256_hex(text: &str) -> String {
    crate::io::sha256_hex(text.as_bytes())
}

impl TuneResult {
    /// A result on `config` with everything but the tune's figures filled in: the model, the
    /// template and its gains (named by [`gains_of`]), the loop period of `[deploy]`, the stored
    /// config and its hash.
    pub fn on(config: &Config, method: &str, template: TemplateKind, gains: Vec<Gain>) -> Self {
        let text = config.to_toml_string();
        TuneResult {
            schema: RESULT_SCHEMA,
            nxtbal_version: env!("CARGO_PKG_VERSION").to_string(),
            created_utc: crate::io::utc_now_iso(),
            model: config.kind(),
            method: method.to_string(),
            robust: false,
            template,
            loop_period_ms: config.deploy.loop_period_ms,
            seed: 0,
            evaluations: 0,
            wall_s: 0.0,
            config_hash: sha256_hex(&text),
            gains,
            cost: Costs::default(),
            margins: None,
            method_details: None,
            held_out: None,
            config: text,
        }
    }

    /// The gain values in order.
    pub fn gain_values(&self) -> Vec<f64> {
        self.gains.iter().map(|g| g.value).collect()
    }

    /// The program's gains: the values through the one parser of
    /// [`crate::control::program::ProgramGains`], its count and finiteness checked.
    pub fn program_gains(&self) -> Result<ProgramGains, ConfigError> {
        ProgramGains::from_values(self.template, &self.gain_values()).map_err(|e| {
            ConfigError::Invalid {
                key: "gains".into(),
                value: format!("{:?}", self.gain_values()),
                rule: e.to_string(),
            }
        })
    }

    /// The result as TOML.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("a result always serialises")
    }

    /// The config the result was tuned on, with `overrides` applied.
    pub fn config(&self, overrides: &[String]) -> Result<Config, ConfigError> {
        Config::from_toml_str(&self.config, "the result's config", overrides)
    }

    /// Parses a result: its schema is checked first (an older one gets a message saying so),
    /// then its fields, the hash of its stored config and the config itself.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<TuneResult, ConfigError> {
        let schema_error = |message: String| ConfigError::Schema {
            origin: origin.to_string(),
            key: "schema".into(),
            message,
        };
        let table: toml::Table =
            text.parse()
                .map_err(|e: toml::de::Error| ConfigError::Syntax {
                    origin: origin.to_string(),
                    message: e.to_string().trim().to_string(),
                })?;
        match table.get("schema").and_then(toml::Value::as_integer) {
            Some(s) if s == i64::from(RESULT_SCHEMA) => {}
            Some(s) => {
                return Err(schema_error(format!(
                    "is {s}; this nxtbal reads result schema {RESULT_SCHEMA}: tune again with this \
                     nxtbal (or use the nxtbal that wrote it)"
                )))
            }
            // A config, not a result: a robot file or a seed config has a [model] or [robot]
            // table and no gains.
            None if ["model", "robot", "deploy", "physical", "actuator", "sim"]
                .iter()
                .any(|k| table.get(*k).is_some_and(toml::Value::is_table))
                && !table.contains_key("gains")
                && !table.contains_key("k_f") =>
            {
                return Err(schema_error(
                    "missing: this is a config (a robot file or a seed config), not a tune's \
                     result; give it with --config, or tune it (`nxtbal tune --config FILE`) and \
                     pass the result.toml that writes to --result"
                        .into(),
                ));
            }
            None => {
                let what = if table.contains_key("k_f") {
                    "a robot tune's result"
                } else {
                    "a seed tune's result"
                };
                return Err(schema_error(format!(
                    "missing: this is {what} of an older nxtbal (before result schema \
                     {RESULT_SCHEMA}); run `nxtbal tune` again on its config to write a current one"
                )));
            }
        }
        let result: TuneResult = serde_path_to_error::deserialize(toml::Value::Table(table))
            .map_err(|e| ConfigError::Schema {
                origin: origin.to_string(),
                key: e.path().to_string(),
                message: e
                    .into_inner()
                    .to_string()
                    .lines()
                    .next()
                    .unwrap_or("")
                    .into(),
            })?;
        result.program_gains()?;
        let hash = sha256_hex(&result.config);
        if hash != result.config_hash {
            return Err(ConfigError::Invalid {
                key: "config_hash".into(),
                value: format!("{:?}", result.config_hash),
                rule: format!(
                    "does not match the stored config (which hashes to {hash}); the file was \
                     edited: tune again, or restore it"
                ),
            });
        }
        let config = result.config(&[])?;
        if config.kind() != result.model {
            return Err(ConfigError::Invalid {
                key: "model".into(),
                value: format!("{:?}", result.model.name()),
                rule: format!(
                    "must match the stored config's model.kind ({:?})",
                    config.kind().name()
                ),
            });
        }
        Ok(result)
    }

    /// Reads a result file (see [`TuneResult::from_toml_str`]).
    pub fn load(path: &Path) -> Result<TuneResult, ConfigError> {
        let origin = path.display().to_string();
        let unreadable = |message: String| ConfigError::Unreadable {
            origin: origin.clone(),
            message,
        };
        let bytes = crate::io::read_input_file(path, crate::io::MAX_INPUT_FILE_BYTES)
            .map_err(|e| unreadable(e.to_string()))?;
        let text = String::from_utf8(bytes).map_err(|e| unreadable(format!("not UTF-8: {e}")))?;
        TuneResult::from_toml_str(&text, &origin)
    }
}

/// The keys whose values differ between two configs, as `key: a → b` (dotted keys, sorted).
pub fn config_differences(tuned: &Config, used: &Config) -> Vec<String> {
    fn flatten(prefix: &str, value: &toml::Value, out: &mut Vec<(String, String)>) {
        match value {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    flatten(&key, v, out);
                }
            }
            other => out.push((prefix.to_string(), other.to_string())),
        }
    }
    let pairs = |c: &Config| {
        let mut out = Vec::new();
        let value = toml::Value::try_from(c).expect("a config always serialises");
        flatten("", &value, &mut out);
        out.into_iter()
            .collect::<std::collections::BTreeMap<_, _>>()
    };
    let (a, b) = (pairs(tuned), pairs(used));
    let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
    keys.sort();
    keys.dedup();
    let none = "(none)".to_string();
    keys.into_iter()
        .filter(|k| a.get(*k) != b.get(*k))
        .map(|k| {
            format!(
                "{k}: {} → {}",
                a.get(k).unwrap_or(&none),
                b.get(k).unwrap_or(&none)
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(config: &Config) -> TuneResult {
        let kind = config.deploy.template;
        let values: Vec<f64> = (0..kind.gains().len()).map(|i| 1.5 + i as f64).collect();
        let program = ProgramGains::from_values(kind, &values).unwrap();
        let mut r = TuneResult::on(config, "lqr", kind, gains_of(&program));
        r.cost.kind = "quadratic".into();
        r.cost.nominal = 2.0;
        r
    }

    #[test]
    fn results_of_both_models_round_trip() {
        for config in [Config::seed(), Config::nxtway()] {
            let r = sample(&config);
            let again = TuneResult::from_toml_str(&r.to_toml_string(), "rt").unwrap();
            assert_eq!(again, r);
            assert_eq!(again.config(&[]).unwrap(), config);
            assert_eq!(again.loop_period_ms, config.deploy.loop_period_ms);
        }
    }

    #[test]
    fn the_gains_are_named_by_the_table_and_a_wrong_count_is_refused_naming_the_template() {
        let r = sample(&Config::nxtway());
        let names: Vec<&str> = r.gains.iter().map(|g| g.name.as_str()).collect();
        // The servo template's constants in servo.nxc, in its order, with their units.
        assert_eq!(
            names,
            ["K_THETA", "K_PSI", "K_THETA_DOT", "K_PSI_DOT", "K_I"]
        );
        assert_eq!(r.gains[4].unit, "V/(rad s)");
        let mut short = r.clone();
        short.gains.pop();
        match TuneResult::from_toml_str(&short.to_toml_string(), "short").unwrap_err() {
            ConfigError::Invalid { key, rule, .. } => {
                assert_eq!(key, "gains");
                assert!(rule.contains("the servo template takes 5 gains"), "{rule}");
                assert!(rule.contains("got 4"), "{rule}");
            }
            other => panic!("unexpected {other:?}"),
        }
    }

    #[test]
    fn an_older_schema_is_named_not_dumped() {
        for (old, what) in [
            ("method = \"pso\"\ngains = [1.0, 2.0]\n", "seed tune"),
            (
                "method = \"lqr\"\nk_f = [1.0, 2.0, 3.0, 4.0]\nk_i = 1.0\n",
                "robot tune",
            ),
        ] {
            match TuneResult::from_toml_str(old, "old").unwrap_err() {
                ConfigError::Schema { key, message, .. } => {
                    assert_eq!(key, "schema");
                    assert!(
                        message.contains(what) && message.contains("older"),
                        "{message}"
                    );
                }
                other => panic!("unexpected {other:?}"),
            }
        }
    }

    /// A config given as a result (the robot file, the embedded seed config) is named as a
    /// config, with what to do, not as an older result.
    #[test]
    fn a_config_given_as_a_result_is_named_a_config() {
        for text in [
            crate::config::NXTWAY_CONFIG_TOML,
            crate::config::SEED_CONFIG_TOML,
        ] {
            match TuneResult::from_toml_str(text, "nxtbal.toml").unwrap_err() {
                ConfigError::Schema { key, message, .. } => {
                    assert_eq!(key, "schema");
                    assert!(
                        message.contains("this is a config") && message.contains("--config"),
                        "{message}"
                    );
                }
                other => panic!("unexpected {other:?}"),
            }
        }
    }

    #[test]
    fn the_hash_covers_the_stored_text_and_an_edit_is_caught() {
        let r = sample(&Config::seed());
        assert_eq!(r.config_hash, sha256_hex(&r.config));
        let edited = r.to_toml_string().replace("seed = 2012", "seed = 2013");
        let e = TuneResult::from_toml_str(&edited, "edited").unwrap_err();
        assert!(
            matches!(e, ConfigError::Invalid { ref key, .. } if key == "config_hash"),
            "{e:?}"
        );
    }

    #[test]
    fn differences_name_the_key_and_both_values() {
        let a = Config::nxtway();
        let b = Config::from_toml_str(
            crate::config::NXTWAY_CONFIG_TOML,
            "gs",
            &["deploy.loop_period_ms=10".into()],
        )
        .unwrap();
        assert_eq!(
            config_differences(&a, &b),
            vec!["deploy.loop_period_ms: 4 → 10".to_string()]
        );
        assert!(config_differences(&a, &a).is_empty());
    }
}

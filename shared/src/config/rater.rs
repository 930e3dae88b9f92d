//! [`RaterConfig`]: what a simulated rater does, as a serde struct with
//! validation whose errors name the field: the file of `mlrl rater simulated
//! --rater FILE`, or a run config's `[simulated_rater]` table (which takes
//! its classes from `rating.classes`, so it leaves `classes` out). It lives
//! here, not in the raters crate, because the run config holds it.
//!
//! ```toml
//! classes = 4              # required in a rater file; absent in [simulated_rater]
//! range = [0.0, 30.0]      # optional; default [0, L] for segments of L steps
//! rationality = 2.0        # optional β; absent: deterministic
//! mistake = 0.1            # ε, default 0
//! myopic_gamma = 0.99      # γ, default 1 (no discounting)
//! skip_below = 5.0         # optional
//! random_classes = false   # true: the floor, classes drawn uniformly, uninformative
//! [calibration]            # optional: quantile bins
//! history = 1000
//! min_count = 100
//! ```

use crate::InputError;
use serde::{Deserialize, Serialize};
use std::fmt::Display;

/// The section name a rater file's errors start with (`rater.classes = …`).
const SECTION: &str = "rater";
/// The run config's table.
pub const RUN_SECTION: &str = "simulated_rater";

/// A simulated rater's configuration. Every noise model is off by default,
/// which is RbRL's rater: `classes` equal-width bins of the true return over
/// [0, L]. Unknown fields are errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RaterConfig {
    /// n: the number of rating classes, 2 to 10; class 0 is the lowest. In a
    /// run config's `[simulated_rater]` it is left out (0 here): the run's
    /// `rating.classes` is used.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub classes: u32,
    /// `[lo, hi]`: the range of the true (undiscounted) segment return that
    /// the fixed bins divide; absent, `[0, L]` for a segment of L steps (DMC
    /// rewards are in [0, 1]). Returns outside it get the outer classes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub range: Option<[f64; 2]>,
    /// β > 0 of the stochastic rater: the class is drawn with probability
    /// ∝ exp(−β × distance from the return to its bin). Absent: the
    /// deterministic rater (β → ∞).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rationality: Option<f64>,
    /// ε in [0, 1]: the probability that the class moves to a neighbour.
    #[serde(default)]
    pub mistake: f64,
    /// γ in (0, 1]: the myopic rater judges `Σ_t γ^(L−1−t) r_t`; 1 is the
    /// plain sum.
    #[serde(default = "one")]
    pub myopic_gamma: f64,
    /// No rating for a segment whose true (undiscounted) return is below this.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skip_below: Option<f64>,
    /// Bins at the quantiles of recent returns instead of the fixed range.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<Calibration>,
    /// The floor of a learning claim: every class is drawn uniformly from
    /// 0..n with the rater's generator, whatever the segment. A run rated so
    /// goes through every step of its algorithm with ratings that carry no
    /// information about the task, so what it reaches is what the rest of
    /// the method does without learning from ratings.
    #[serde(default, skip_serializing_if = "is_false")]
    pub random_classes: bool,
}

/// Calibrated bins: edges at the k/n quantiles of the judged (after myopic
/// discounting) returns of the last `history` rated segments, used once at
/// least `min_count` have been rated; the fixed range until then.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Calibration {
    /// How many of the most recent returns are kept (a ring buffer).
    pub history: usize,
    /// How many returns are needed before the quantiles replace the fixed range.
    pub min_count: usize,
}

impl Default for Calibration {
    /// 1000 returns (RbRL's whole walker budget), from the 100th on (after
    /// RbRL's first round of 100 ratings).
    fn default() -> Self {
        Calibration {
            history: 1000,
            min_count: 100,
        }
    }
}

fn one() -> f64 {
    1.0
}

fn is_false(b: &bool) -> bool {
    !*b
}

fn is_zero(n: &u32) -> bool {
    *n == 0
}

impl Default for RaterConfig {
    /// A run config's `[simulated_rater]` when absent: no noise, classes
    /// from the run.
    fn default() -> Self {
        RaterConfig::new(0)
    }
}

impl RaterConfig {
    /// RbRL's rater: `classes` equal-width bins of the true return over
    /// [0, L], no noise.
    pub fn new(classes: u32) -> RaterConfig {
        RaterConfig {
            classes,
            range: None,
            rationality: None,
            mistake: 0.0,
            myopic_gamma: 1.0,
            skip_below: None,
            calibration: None,
            random_classes: false,
        }
    }

    /// Whether every noise model is off (RbRL's rater).
    pub fn is_noiseless(&self) -> bool {
        *self == RaterConfig::new(self.classes)
    }

    /// This config for a run of `classes` rating classes (a run config's
    /// table, whose `classes` is left out).
    pub fn for_run(&self, classes: u32) -> RaterConfig {
        RaterConfig {
            classes,
            ..self.clone()
        }
    }

    /// Checks every range; the error reads `rater.field = value: expected …`.
    pub fn validate(&self) -> Result<(), InputError> {
        self.validate_in(SECTION)
    }

    /// A run config's `[simulated_rater]` table, for a run of `classes`
    /// classes: `classes` must be left out, the rest as [`Self::validate`]
    /// with errors that read `simulated_rater.field = …`.
    pub fn validate_for_run(&self, classes: u32) -> Result<(), InputError> {
        check_in(
            RUN_SECTION,
            "classes",
            self.classes,
            self.classes == 0,
            &format!(
                "no value: the simulated rater rates in the run's rating.classes (= {classes})"
            ),
        )?;
        self.for_run(classes).validate_in(RUN_SECTION)
    }

    fn validate_in(&self, section: &str) -> Result<(), InputError> {
        let check = |field: &str, value: String, ok: bool, expected: &str| {
            check_in(section, field, value, ok, expected)
        };
        let n = self.classes;
        if n == 0 {
            return Err(crate::input_error!(
                "{section}.classes is not set: expected the number of rating classes"
            ));
        }
        super::check_classes(&format!("{section}.classes"), n)?;
        if let Some([lo, hi]) = self.range {
            check(
                "range",
                format!("[{lo}, {hi}]"),
                lo.is_finite() && hi.is_finite() && lo < hi,
                "[lo, hi] with finite lo < hi",
            )?;
        }
        if let Some(beta) = self.rationality {
            check(
                "rationality",
                beta.to_string(),
                beta.is_finite() && beta > 0.0,
                "a finite number > 0 (leave it out for the deterministic rater)",
            )?;
        }
        let eps = self.mistake;
        check(
            "mistake",
            eps.to_string(),
            (0.0..=1.0).contains(&eps),
            "a number in [0, 1]",
        )?;
        let gamma = self.myopic_gamma;
        check(
            "myopic_gamma",
            gamma.to_string(),
            gamma > 0.0 && gamma <= 1.0,
            "a number in (0, 1]",
        )?;
        if let Some(t) = self.skip_below {
            check(
                "skip_below",
                t.to_string(),
                t.is_finite(),
                "a finite number",
            )?;
        }
        if let Some(c) = &self.calibration {
            check(
                "calibration.min_count",
                c.min_count.to_string(),
                c.min_count >= 2,
                "an integer ≥ 2 (quantiles of one return are all equal)",
            )?;
            check(
                "calibration.history",
                c.history.to_string(),
                c.history >= c.min_count,
                &format!(
                    "an integer ≥ {section}.calibration.min_count = {}",
                    c.min_count
                ),
            )?;
        }
        Ok(())
    }
}

/// `section.field = value: expected what` unless `ok`.
fn check_in(
    section: &str,
    field: &str,
    value: impl Display,
    ok: bool,
    expected: &str,
) -> Result<(), InputError> {
    super::check(&format!("{section}.{field}"), value, ok, expected)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<RaterConfig, String> {
        toml::from_str(text).map_err(|e| e.to_string())
    }

    fn error_of(c: &RaterConfig) -> String {
        c.validate().expect_err("should be invalid").0
    }

    #[test]
    fn defaults_are_rbrl_s_rater() {
        let c = parse("classes = 4").unwrap();
        assert_eq!(c, RaterConfig::new(4));
        c.validate().unwrap();
    }

    #[test]
    fn a_full_table_parses_and_round_trips() {
        let text = "classes = 5\nrange = [0.0, 30.0]\nrationality = 2.0\nmistake = 0.1\n\
                    myopic_gamma = 0.9\nskip_below = 5.0\n[calibration]\nhistory = 200\nmin_count = 20\n";
        let c = parse(text).unwrap();
        assert_eq!(
            c,
            RaterConfig {
                classes: 5,
                range: Some([0.0, 30.0]),
                rationality: Some(2.0),
                mistake: 0.1,
                myopic_gamma: 0.9,
                skip_below: Some(5.0),
                calibration: Some(Calibration {
                    history: 200,
                    min_count: 20
                }),
                random_classes: false,
            }
        );
        c.validate().unwrap();
        assert_eq!(parse(&toml::to_string(&c).unwrap()).unwrap(), c);
        // An empty [calibration] table takes its defaults.
        let c = parse("classes = 3\n[calibration]\n").unwrap();
        assert_eq!(c.calibration, Some(Calibration::default()));
    }

    #[test]
    fn unknown_and_missing_fields_are_named() {
        let e = parse("classes = 4\nmistakes = 0.1").unwrap_err();
        assert!(e.contains("mistakes"), "{e}");
        let e = parse("classes = 4\n[calibration]\nhistroy = 9").unwrap_err();
        assert!(e.contains("histroy"), "{e}");
        // A rater file must say how many classes (a run config's table must not).
        let e = parse("mistake = 0.1").unwrap().validate().unwrap_err().0;
        assert!(e.starts_with("rater.classes is not set"), "{e}");
    }

    #[test]
    fn validation_errors_name_the_field() {
        let base = RaterConfig::new(4);
        let cases: Vec<(RaterConfig, &str)> = vec![
            (RaterConfig::new(1), "rater.classes = 1:"),
            (RaterConfig::new(11), "rater.classes = 11:"),
            (
                RaterConfig {
                    range: Some([5.0, 5.0]),
                    ..base.clone()
                },
                "rater.range = [5, 5]:",
            ),
            (
                RaterConfig {
                    range: Some([0.0, f64::INFINITY]),
                    ..base.clone()
                },
                "rater.range = [0, inf]:",
            ),
            (
                RaterConfig {
                    rationality: Some(0.0),
                    ..base.clone()
                },
                "rater.rationality = 0:",
            ),
            (
                RaterConfig {
                    rationality: Some(f64::NAN),
                    ..base.clone()
                },
                "rater.rationality = NaN:",
            ),
            (
                RaterConfig {
                    mistake: 1.5,
                    ..base.clone()
                },
                "rater.mistake = 1.5:",
            ),
            (
                RaterConfig {
                    mistake: -0.1,
                    ..base.clone()
                },
                "rater.mistake = -0.1:",
            ),
            (
                RaterConfig {
                    myopic_gamma: 0.0,
                    ..base.clone()
                },
                "rater.myopic_gamma = 0:",
            ),
            (
                RaterConfig {
                    myopic_gamma: 1.01,
                    ..base.clone()
                },
                "rater.myopic_gamma = 1.01:",
            ),
            (
                RaterConfig {
                    skip_below: Some(f64::NAN),
                    ..base.clone()
                },
                "rater.skip_below = NaN:",
            ),
            (
                RaterConfig {
                    calibration: Some(Calibration {
                        history: 10,
                        min_count: 1,
                    }),
                    ..base.clone()
                },
                "rater.calibration.min_count = 1:",
            ),
            (
                RaterConfig {
                    calibration: Some(Calibration {
                        history: 50,
                        min_count: 100,
                    }),
                    ..base.clone()
                },
                "rater.calibration.history = 50: expected an integer ≥ rater.calibration.min_count = 100",
            ),
        ];
        for (c, start) in cases {
            let e = error_of(&c);
            assert!(e.starts_with(start), "{e:?} should start with {start:?}");
        }
        // The edges of the accepted ranges pass.
        for c in [
            RaterConfig::new(2),
            RaterConfig::new(10),
            RaterConfig {
                mistake: 1.0,
                myopic_gamma: 1.0,
                ..base.clone()
            },
            RaterConfig {
                calibration: Some(Calibration {
                    history: 2,
                    min_count: 2,
                }),
                ..base
            },
        ] {
            c.validate().unwrap();
        }
    }
}

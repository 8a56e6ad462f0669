//! The planner's settings (`[planner]` of the cell config, or a file of its own).

use std::path::{Path, PathBuf};

use sandcell_cell::CellGeometry;
use serde::{Deserialize, Serialize};

use crate::order::GaParams;
use crate::transition::TransitionParams;

/// The most breakpoints of a feed profile (the wire's `MAX_FEED_POINTS`).
pub const MAX_FEED_POINTS: usize = 8;

/// How the face order is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OrderMethod {
    /// Held–Karp alone up to `exact-default-max-faces` (where it is faster than the GA), the
    /// genetic algorithm above, checked by Held–Karp up to `exact-max-faces`.
    Auto,
    /// Always the genetic algorithm (the paper's method), checked by Held–Karp up to
    /// `exact-max-faces` so that its gap to the optimum is reported.
    Genetic,
}

/// The contact phase of every sanding segment (CELL.md §5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct ContactConfig {
    /// Desired contact force f_d, N (negative: pressing into the belt).
    pub force_n: f64,
    /// Duration of the contact phase, s.
    pub duration_s: f64,
    /// Feed profile: (time from first contact in s, advance of x_d into the belt in m).
    pub feed: Vec<(f64, f64)>,
    /// Speed of the approach towards the belt (x), m/s.
    pub approach_speed_m_s: f64,
}

impl Default for ContactConfig {
    fn default() -> Self {
        Self {
            force_n: -25.0,
            duration_s: 45.0,
            feed: vec![(0.0, 0.0), (15.0, 0.5e-3), (30.0, 1.0e-3), (40.0, 1.2e-3)],
            approach_speed_m_s: 0.01,
        }
    }
}

/// Everything the planner needs to know besides the cell geometry and the model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// The cell's geometry, bodies included.
    pub geometry: CellGeometry,
    /// Distance every moving body keeps from every fixed body in free motion, m.
    pub margin_m: f64,
    /// Distance the gripper keeps from the belt while the object is in contact, m.
    pub contact_margin_m: f64,
    /// Gap between the face and the belt where the approach starts, m.
    pub standoff_m: f64,
    /// Weights w of eq. 12 [1, 1, m/rad, m/rad]: rotations count as the arc they move a point
    /// this far from the axis.
    pub weights: [f64; 4],
    /// Order method.
    pub order: OrderMethod,
    /// Held–Karp checks the GA up to this many faces (at most 16).
    pub exact_max_faces: usize,
    /// `auto` uses Held–Karp alone up to this many faces: below 15 it is faster than the GA
    /// (docs/benchmarks.md).
    pub exact_default_max_faces: usize,
    /// Genetic algorithm.
    pub genetic: GaParams,
    /// Transitions.
    pub transition: TransitionParams,
    /// Contact phase.
    pub contact: ContactConfig,
    /// Waypoint period, s.
    pub period_s: f64,
    /// The box, object frame, that any object the cell can model lies in (the modeler's field
    /// limits): the moves between scan views, made before a model exists, are checked with it
    /// in place of the object.
    pub scan_envelope: ScanEnvelope,
}

/// An axis-aligned box in the object frame, m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ScanEnvelope {
    /// Lower corner.
    pub min: [f64; 3],
    /// Upper corner.
    pub max: [f64; 3],
}

impl Default for ScanEnvelope {
    fn default() -> Self {
        Self { min: [-0.15, -0.15, 0.0], max: [0.15, 0.15, 0.20] }
    }
}

impl ScanEnvelope {
    /// The box's eight corners.
    pub fn corners(&self) -> Vec<nalgebra::Point3<f64>> {
        let (a, b) = (self.min, self.max);
        (0..8)
            .map(|k| {
                nalgebra::Point3::new(
                    if k & 1 == 0 { a[0] } else { b[0] },
                    if k & 2 == 0 { a[1] } else { b[1] },
                    if k & 4 == 0 { a[2] } else { b[2] },
                )
            })
            .collect()
    }
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            geometry: CellGeometry::default(),
            margin_m: 0.005,
            contact_margin_m: 0.001,
            standoff_m: 0.01,
            weights: [1.0, 1.0, 0.15, 0.15],
            order: OrderMethod::Auto,
            exact_max_faces: crate::order::HELD_KARP_MAX_FACES,
            exact_default_max_faces: 14,
            genetic: GaParams::default(),
            transition: TransitionParams::default(),
            contact: ContactConfig::default(),
            period_s: 1e-3,
            scan_envelope: ScanEnvelope::default(),
        }
    }
}

/// A setting is out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("planner config: {key} = {value} is out of range: {expected}")]
pub struct ConfigError {
    /// The setting.
    pub key: String,
    /// Its value.
    pub value: String,
    /// What is allowed.
    pub expected: &'static str,
}

/// A planner config file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// It cannot be read.
    #[error("cannot read the planner config {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// It is not a valid planner config.
    #[error("the planner config {path} is invalid: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong, with the key.
        message: String,
    },
}

impl PlannerConfig {
    /// Reads a TOML file; every key not given keeps its default.
    pub fn load(path: &Path) -> Result<Self, LoadError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| LoadError::Read { path: path.to_owned(), source })?;
        let config: Self = toml::from_str(&text)
            .map_err(|e| LoadError::Invalid { path: path.to_owned(), message: e.to_string() })?;
        config
            .validate()
            .map_err(|e| LoadError::Invalid { path: path.to_owned(), message: e.to_string() })?;
        Ok(config)
    }

    /// Checks every value.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.geometry.validate().map_err(|e| ConfigError {
            key: format!("geometry.{}", e.key),
            value: e.value,
            expected: e.expected,
        })?;
        let positive = [
            ("standoff-m", self.standoff_m),
            ("period-s", self.period_s),
            ("transition.max-step-m", self.transition.max_step_m),
            ("transition.rrt-step-m", self.transition.rrt_step_m),
            ("contact.duration-s", self.contact.duration_s),
            ("contact.approach-speed-m-s", self.contact.approach_speed_m_s),
        ];
        for (key, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(ConfigError {
                    key: key.to_owned(),
                    value: value.to_string(),
                    expected: "positive",
                });
            }
        }
        for (key, value) in
            [("margin-m", self.margin_m), ("contact-margin-m", self.contact_margin_m)]
        {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ConfigError {
                    key: key.to_owned(),
                    value: value.to_string(),
                    expected: "not negative",
                });
            }
        }
        if self.weights.iter().any(|w| !(w.is_finite() && *w > 0.0)) {
            return Err(ConfigError {
                key: "weights".to_owned(),
                value: format!("{:?}", self.weights),
                expected: "four positive numbers",
            });
        }
        let feed = &self.contact.feed;
        let increasing = feed.windows(2).all(|p| p[1].0 > p[0].0);
        if feed.len() > MAX_FEED_POINTS || !increasing || feed.iter().any(|p| p.0 < 0.0) {
            return Err(ConfigError {
                key: "contact.feed".to_owned(),
                value: format!("{feed:?}"),
                expected: "at most 8 (time, advance) points in increasing time from 0",
            });
        }
        if self.exact_max_faces > crate::order::HELD_KARP_MAX_FACES
            || self.exact_default_max_faces > self.exact_max_faces
        {
            return Err(ConfigError {
                key: "exact-max-faces / exact-default-max-faces".to_owned(),
                value: format!("{} / {}", self.exact_max_faces, self.exact_default_max_faces),
                expected: "exact-default-max-faces ≤ exact-max-faces ≤ 16",
            });
        }
        let envelope = &self.scan_envelope;
        let ordered = (0..3).all(|i| {
            envelope.min[i].is_finite()
                && envelope.max[i].is_finite()
                && envelope.min[i] < envelope.max[i]
        });
        if !ordered {
            return Err(ConfigError {
                key: "scan-envelope".to_owned(),
                value: format!("{:?}..{:?}", envelope.min, envelope.max),
                expected: "finite corners with min below max on every axis",
            });
        }
        if self.genetic.population < 2 || self.genetic.generations == 0 {
            return Err(ConfigError {
                key: "genetic.population / generations".to_owned(),
                value: format!("{} / {}", self.genetic.population, self.genetic.generations),
                expected: "a population of at least 2 and at least one generation",
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_sets_what_it_names_and_keeps_the_defaults_of_the_rest() {
        let config: PlannerConfig =
            toml::from_str("margin-m = 0.01\n[contact]\nduration-s = 30.0\n").unwrap();
        assert_eq!(config.margin_m, 0.01);
        assert_eq!(config.contact.duration_s, 30.0);
        assert_eq!(config.contact.force_n, -25.0);
        assert!(config.validate().is_ok());
        assert!(toml::from_str::<PlannerConfig>("margin = 0.01").is_err(), "unknown keys fail");
    }

    #[test]
    fn out_of_range_values_are_named() {
        let config = PlannerConfig {
            contact: ContactConfig { feed: vec![(10.0, 0.0), (5.0, 0.001)], ..Default::default() },
            ..Default::default()
        };
        assert_eq!(config.validate().unwrap_err().key, "contact.feed");
        let mut config = PlannerConfig::default();
        config.geometry.limits.min[0] = 2.0;
        assert_eq!(config.validate().unwrap_err().key, "geometry.limits.min[0]");
    }
}

//! The acceptance filter (field defaults): every object's force-closure error below 0.25,
//! mean contact distance under 5 mm, deepest penetration (both directions) under 5 mm, no
//! point more than 5 mm below the table, self-penetration and joint-limit violation small.
//! Optionally (`min_q1`, stage `filter` with a `metrics` input) a Q1 above a floor: force
//! closure as the metrics measure it, which the energies alone do not promise.

use serde::{Deserialize, Serialize};

use crate::energy::Terms;

/// Acceptance thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Thresholds {
    /// Largest per-object force-closure error.
    pub fc_max: f64,
    /// Largest mean contact distance (mm).
    pub contact_mm: f64,
    /// Largest penetration depth, hand into objects or objects into hand (mm).
    pub pen_mm: f64,
    /// Largest depth below the table (mm).
    pub table_mm: f64,
    /// Largest self-penetration, summed over keypoint pairs (mm).
    pub spen_mm: f64,
    /// Largest joint-limit violation, summed (rad).
    pub joints: f64,
    /// When set, a grasp's Q1 (the least over its objects, as stage `metrics` measures it)
    /// must be above this: 0 asks for force closure on every object. Only stage `filter`
    /// with a `metrics` input knows Q1; synthesis refuses it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub min_q1: Option<f64>,
}

impl Default for Thresholds {
    fn default() -> Self {
        Thresholds {
            fc_max: 0.25,
            contact_mm: 5.0,
            pen_mm: 5.0,
            table_mm: 5.0,
            spen_mm: 5.0,
            joints: 0.1,
            min_q1: None,
        }
    }
}

/// The measures a grasp is judged on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measures {
    /// Largest per-object force-closure error.
    pub fc_max: f64,
    /// Mean contact distance (mm).
    pub contact_mm: f64,
    /// Deepest penetration (mm).
    pub pen_mm: f64,
    /// Deepest point below the table (mm).
    pub table_mm: f64,
    /// Self-penetration (mm).
    pub spen_mm: f64,
    /// Joint-limit violation (rad).
    pub joints: f64,
    /// Q1, the least over the objects, where it was measured (NaN: it could not be).
    pub q1: Option<f64>,
}

impl Measures {
    /// The measures of an optimised proposal's energy terms, for a scene of `objects` objects.
    pub fn of(terms: &Terms, objects: usize) -> Measures {
        Measures {
            fc_max: terms.fc_max(objects),
            contact_mm: terms.contact_mean_m * 1000.0,
            pen_mm: terms.max_pen_m * 1000.0,
            table_mm: terms.max_table_m * 1000.0,
            spen_mm: terms.spen_m * 1000.0,
            joints: terms.joints_rad,
            q1: None,
        }
    }
}

/// The acceptance criteria, in the order the filter checks them. A rejected grasp's
/// `reject_reason` is the name of the first one it fails; the measured values stand in
/// their own columns (`e_fc`, `contact_mm`, `pen_mm`, `table_mm`, `e_spen`, `e_joints`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Criterion {
    /// Largest per-object force-closure error.
    Fc,
    /// Mean contact distance.
    Contact,
    /// Deepest penetration, both directions.
    Pen,
    /// Depth below the table.
    Table,
    /// Self-penetration.
    Spen,
    /// Joint-limit violation.
    Joints,
    /// Q1 at or below `min_q1` (or not measured).
    Q1,
}

impl Criterion {
    /// Every criterion, in checking order.
    pub const ALL: [Criterion; 7] = [
        Criterion::Fc,
        Criterion::Contact,
        Criterion::Pen,
        Criterion::Table,
        Criterion::Spen,
        Criterion::Joints,
        Criterion::Q1,
    ];

    /// The name written to `reject_reason`.
    pub fn name(self) -> &'static str {
        match self {
            Criterion::Fc => "fc",
            Criterion::Contact => "contact",
            Criterion::Pen => "pen",
            Criterion::Table => "table",
            Criterion::Spen => "spen",
            Criterion::Joints => "joints",
            Criterion::Q1 => "q1",
        }
    }
}

impl Thresholds {
    /// `None` when accepted, else the first criterion that fails (a NaN measure fails).
    pub fn judge(&self, m: &Measures) -> Option<Criterion> {
        let checks = [
            (Criterion::Fc, m.fc_max, self.fc_max),
            (Criterion::Contact, m.contact_mm, self.contact_mm),
            (Criterion::Pen, m.pen_mm, self.pen_mm),
            (Criterion::Table, m.table_mm, self.table_mm),
            (Criterion::Spen, m.spen_mm, self.spen_mm),
            (Criterion::Joints, m.joints, self.joints),
        ];
        let energies = checks
            .into_iter()
            .find(|(_, v, max)| v.is_nan() || v > max)
            .map(|(c, _, _)| c);
        energies.or(match (self.min_q1, m.q1) {
            (None, _) => None,
            (Some(floor), Some(q1)) if q1 > floor => None,
            (Some(_), _) => Some(Criterion::Q1),
        })
    }

    /// Checks the thresholds themselves.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        for (name, v) in [
            ("fc_max", self.fc_max),
            ("contact_mm", self.contact_mm),
            ("pen_mm", self.pen_mm),
            ("table_mm", self.table_mm),
            ("spen_mm", self.spen_mm),
            ("joints", self.joints),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err((name, format!("must be a finite number >= 0, got {v}")));
            }
        }
        if let Some(v) = self.min_q1
            && !(v.is_finite() && v >= 0.0)
        {
            return Err(("min_q1", format!("must be a finite number >= 0, got {v}")));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good() -> Measures {
        Measures {
            fc_max: 0.1,
            contact_mm: 1.0,
            pen_mm: 1.0,
            table_mm: 0.0,
            spen_mm: 0.0,
            joints: 0.0,
            q1: None,
        }
    }

    #[test]
    fn a_q1_floor_rejects_at_or_below_it_and_unmeasured_grasps_after_the_energies() {
        let t = Thresholds {
            min_q1: Some(0.0),
            ..Thresholds::default()
        };
        let with = |q1: Option<f64>| Measures { q1, ..good() };
        assert_eq!(Thresholds::default().judge(&with(None)), None);
        assert_eq!(Thresholds::default().judge(&with(Some(0.0))), None);
        assert_eq!(t.judge(&with(Some(0.01))), None);
        assert_eq!(t.judge(&with(Some(0.0))), Some(Criterion::Q1));
        assert_eq!(t.judge(&with(Some(f64::NAN))), Some(Criterion::Q1));
        assert_eq!(t.judge(&with(None)), Some(Criterion::Q1));
        // The energies' criteria come first.
        let bad_fc = Measures {
            fc_max: 0.3,
            ..with(Some(0.0))
        };
        assert_eq!(t.judge(&bad_fc), Some(Criterion::Fc));
        let floor = Thresholds {
            min_q1: Some(0.05),
            ..t
        };
        assert_eq!(floor.judge(&with(Some(0.04))), Some(Criterion::Q1));
        assert_eq!(floor.judge(&with(Some(0.06))), None);
        assert!(
            Thresholds {
                min_q1: Some(-1.0),
                ..t
            }
            .validate()
            .is_err()
        );
    }
}

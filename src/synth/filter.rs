//! The acceptance filter (field defaults): every object's force-closure error below 0.25,
//! mean contact distance under 5 mm, deepest penetration (both directions) under 5 mm, no
//! point more than 5 mm below the table, self-penetration and joint-limit violation small.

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
}

impl Criterion {
    /// Every criterion, in checking order.
    pub const ALL: [Criterion; 6] = [
        Criterion::Fc,
        Criterion::Contact,
        Criterion::Pen,
        Criterion::Table,
        Criterion::Spen,
        Criterion::Joints,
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
        checks
            .into_iter()
            .find(|(_, v, max)| v.is_nan() || v > max)
            .map(|(c, _, _)| c)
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
        Ok(())
    }
}

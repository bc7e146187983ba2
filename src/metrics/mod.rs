//! Grasp metrics as incremental stages: Q1 (Ferrari-Canny, through an exact 6-D convex hull),
//! penetration depth in both directions, contacts per object and contact ratio, diversity.
//!
//! - `q1`: contact wrenches of friction pyramids and Q1;
//! - `contacts`: contacts and penetration of a posed hand;
//! - `diversity`: mean per-joint standard deviation (degrees);
//! - `stages`: stage kind `metrics`.

mod contacts;
mod diversity;
mod q1;
mod stages;

pub use contacts::{GraspGeometry, LinkContact, grasp_geometry};
pub use diversity::joint_diversity_deg;
pub use q1::{Contact, contact_wrenches, q1, try_q1};
pub use stages::{GraspMetrics, MetricsParams, MetricsStage, grasp_metrics, register};

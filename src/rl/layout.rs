//! The lifting environment's settings ([`LiftConfig`]) and the observation and action
//! layout they give: what the environment ([`super::lift`]) writes and reads, and what a
//! trained policy ([`super::policy`]) records and is checked against, so that neither
//! needs the other for it.
//!
//! Observations are in the hand frame (the wrist body's position and rotation), so turning
//! the whole scene about the vertical axis leaves them unchanged:
//!
//! ```text
//! [0..3)    hand position relative to the pre-grasp, hand frame
//! [3..6)    hand rotation relative to the pre-grasp (axis-angle, hand frame)
//! [6..9)    hand linear velocity, hand frame       [9..12) base hinge velocities
//! then      q, q velocity, q - q_goal (one value per hand dof each), time left (fraction)
//! then per object slot (5; zeros and mask 0 when absent), 20 values each:
//!           mask, position, position - goal position, velocity (hand frame, 3 each),
//!           height gain since the start (m), half extents (object frame, 3),
//!           rotation relative to the hand (6-D: first two columns)
//! then      (only with smooth > 0) the applied residual before this step, one per action
//! ```
//!
//! Actions, all in [-1, 1] (residuals on the scripted baseline, see [`super::lift`]): base
//! position offsets (3), base hinge offsets (3), joint target offsets (one per hand dof),
//! then (only with `squeeze_rad` > 0) one squeeze per object slot (5).

use serde::{Deserialize, Serialize};

/// The observation and action layout of [`super::LiftEnv`] (this module's doc): a policy
/// table records it, and a table of another layout is refused.
pub const LAYOUT: &str = "lift-v1: hand pose/velocity, q, qdot, q - q_goal, time left; 5 object slots x 20; actions: base offsets (6) + joint offsets";

/// Object slots of the observation.
pub const OBJECT_SLOTS: usize = 5;
/// Values per object slot.
pub const OBJECT_VALUES: usize = 20;

/// The environment's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LiftConfig {
    /// Policy steps per second.
    pub control_hz: f64,
    /// Base position offset at full action (m).
    pub move_m: f64,
    /// Base hinge offset at full action (rad).
    pub turn_rad: f64,
    /// Joint target offset at full action (rad).
    pub q_rad: f64,
    /// Weight of the smallest height gain (per m).
    pub w_lift: f64,
    /// Bonus while every object is above `bonus_m`.
    pub w_succ: f64,
    /// Weight of the hand's rotation residue (per rad).
    pub w_rot: f64,
    /// Weight of the mean joint residue (per rad).
    pub w_q: f64,
    /// Weight of the mean object-in-hand residue (per m).
    pub w_obj: f64,
    /// Height gain that earns the bonus (m).
    pub bonus_m: f64,
    /// The applied residual's low-pass factor in [0, 1): 0 applies each action as it is
    /// (left out of the stage's printed parameters then, so that the stage keys of
    /// policies trained before it existed stay the same).
    #[serde(skip_serializing_if = "is_zero")]
    pub smooth: f64,
    /// Extra squeeze per object at full action (rad); 0: no squeeze actions (left out of
    /// the printed parameters then, as `smooth`).
    #[serde(skip_serializing_if = "is_zero")]
    pub squeeze_rad: f64,
    /// Goal observations and rewards. `false` (Table IIc's w/o Goal) zeroes the
    /// observations relative to the goal (q - q_goal, and each object's position - goal
    /// position) and drops the reward's residue terms (w_rot, w_q, w_obj); the hand's pose
    /// relative to the pre-grasp stays, as the hand's own displacement since the reach.
    /// Left out of the printed parameters when true, as `smooth`.
    #[serde(skip_serializing_if = "is_true")]
    pub goal: bool,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn is_true(v: &bool) -> bool {
    *v
}

impl Default for LiftConfig {
    fn default() -> Self {
        LiftConfig {
            control_hz: 25.0,
            move_m: 0.03,
            turn_rad: 0.2,
            q_rad: 0.3,
            w_lift: 10.0,
            w_succ: 1.0,
            w_rot: 0.1,
            w_q: 0.1,
            w_obj: 2.0,
            bonus_m: 0.15,
            smooth: 0.0,
            squeeze_rad: 0.0,
            goal: true,
        }
    }
}

/// Observation length for a hand with `dofs` degrees of freedom.
pub fn obs_len(dofs: usize, cfg: &LiftConfig) -> usize {
    let applied = if cfg.smooth > 0.0 {
        act_len(dofs, cfg)
    } else {
        0
    };
    proprio_len(dofs) + OBJECT_SLOTS * OBJECT_VALUES + applied
}

/// Length of the hand's own part at the start of the observation (hand pose and velocity,
/// q, q velocity, q - q_goal, time left), which the point-cloud student observes as well.
pub fn proprio_len(dofs: usize) -> usize {
    12 + 3 * dofs + 1
}

/// Action length for a hand with `dofs` degrees of freedom: base offsets, joint offsets and
/// (with `squeeze_rad` > 0) one squeeze per object slot.
pub fn act_len(dofs: usize, cfg: &LiftConfig) -> usize {
    let squeeze = if cfg.squeeze_rad > 0.0 {
        OBJECT_SLOTS
    } else {
        0
    };
    6 + dofs + squeeze
}

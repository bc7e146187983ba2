//! The energy of a posed hand in a scene: the terms of the paper's Eq. (1) and their
//! analytic gradients with respect to the hand state (hand-object penetration both ways,
//! the table, self-penetration, joint limits, contact distance, force closure), and the
//! contact pull of the refinement energy (Eq. 3). Synthesis optimises it (MALA, in
//! [`crate::synth`]), refinement minimises it with the pull, the reaching planner takes its
//! penetration terms, and refined and generated grasps are scored with it; none of them
//! needs another's code for it.
//!
//! - `evaluator`: [`Evaluator`], every term reported separately ([`Terms`]), its
//!   [`Weights`] and [`EnergyOptions`];
//! - `force_closure`: the DFC force-closure error and its gradients;
//! - `contacts`: Eq. (1)'s minimum over contact sets ([`select_contacts`]);
//! - `stages`: no stage kind: the energy columns of grasps tables ([`term_columns`]).

mod contacts;
mod evaluator;
mod force_closure;
mod stages;

pub use contacts::select_contacts;
pub use evaluator::{
    ContactPull, DEFAULT_CONTACTS_PER_OBJECT, EnergyOptions, Evaluator, Terms, Weights,
};
pub use force_closure::force_closure_error;
pub use stages::term_columns;

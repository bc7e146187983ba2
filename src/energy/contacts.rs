//! Eq. (1)'s minimum over contact sets at one pose: for each object in turn, each contact
//! slot takes the candidate that minimises the object's weighted force-closure and
//! contact-distance energy (coordinate descent, three sweeps at most). Synthesis chooses
//! its contacts this way during and after the optimisation; refinement and generation
//! score a grasp without stored contacts with the contacts it gives.

use super::evaluator::{Candidates, Evaluator, Terms};

/// Chooses each object's contacts for `state` by coordinate descent over the
/// `n_candidates` candidates, starting from `contacts` (`contacts.len() / n_objects` per
/// object). `terms` and `grad` are the energy and its gradient at `state` with `contacts`;
/// the new contacts are kept, with their terms and gradient, when the total energy does not
/// rise, and `contacts` is restored otherwise.
pub fn select_contacts(
    eval: &mut Evaluator<'_>,
    state: &[f64],
    contacts: &mut [u16],
    terms: &mut Terms,
    grad: &mut [f64],
    n_objects: usize,
    n_candidates: usize,
) {
    let per = contacts.len() / n_objects.max(1);
    let old = contacts.to_vec();
    // Forward kinematics at the state.
    eval.evaluate(state, contacts, None);
    let mut cands = Candidates::default();
    for j in 0..n_objects {
        eval.candidates(j, &mut cands);
        let cs = &mut contacts[j * per..(j + 1) * per];
        let mut best = cands.energy(cs);
        for _ in 0..3 {
            let mut improved = false;
            for k in 0..per {
                // The slot's best candidate with the others fixed: sums of the others plus
                // each candidate's own force, torque and distance.
                let (c, e) = cands.best_for_slot(cs, k, n_candidates);
                if e < best - 1e-12 {
                    best = e;
                    cs[k] = c;
                    improved = true;
                }
            }
            if !improved {
                break;
            }
        }
    }
    let mut new_grad = vec![0.0; state.len()];
    let new_terms = eval.evaluate(state, contacts, Some(&mut new_grad));
    if new_terms.total <= terms.total {
        *terms = new_terms;
        grad.copy_from_slice(&new_grad);
    } else {
        contacts.copy_from_slice(&old);
    }
}

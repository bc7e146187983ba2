//! The optimiser: annealed Langevin steps with Metropolis acceptance (the "MALA" of DFC),
//! then an optional Adam refinement, for one proposal at a time. Proposals are independent
//! (each has its own random stream and gradient statistics), so a batch gives the same
//! results however it is split across threads or shards.
//!
//! Step t < mala_steps:
//!   s_t = step * step_decay^(t / step_period),  T_t = temperature * temp_decay^(t / temp_period)
//!   v   = mu v + (1 - mu) g^2                        (per coordinate, RMSProp-style)
//!   H'  = H - s_t g / (sqrt(v) + 1e-8) + noise * s_t N(0, 1)
//!   each object's contacts: with probability `switch_probability`, one is redrawn
//!   accept with probability min(1, exp((E - E') / T_t))
//!   every `select_every` steps: each object's contacts become the best candidates for the
//!   current pose (coordinate descent), Eq. (1)'s minimum over contact sets
//! With RMS-normalised gradients every coordinate moves about s_t per step; the literal
//! Langevin drift s^2/2 g would move the hand tens of micrometres, so the drift is first
//! order, as in the reference implementation. Steps t >= mala_steps: Adam on fixed contacts
//! with learning rate `refine_step`, keeping only steps that lower the energy.
//!
//! With the default `noise = 0` this is not a Langevin sampler: the proposal is
//! deterministic given the contacts, the randomness is in the contact switches and the
//! Metropolis test, and no proposal-density correction is made (the reference adds noise
//! and makes none either). The noise is a parameter; the README gives the measurement
//! behind the default.

use serde::{Deserialize, Serialize};

use crate::energy::{Evaluator, Terms, select_contacts};
use crate::math::Rng;

/// Step-size and temperature schedules and the switching rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Schedule {
    /// Initial step size (state units per step after normalisation).
    pub step: f64,
    /// Step decay factor.
    pub step_decay: f64,
    /// Steps between step decays.
    pub step_period: usize,
    /// Initial temperature.
    pub temperature: f64,
    /// Temperature decay factor.
    pub temp_decay: f64,
    /// Steps between temperature decays.
    pub temp_period: usize,
    /// Probability per step and object of redrawing one contact.
    pub switch_probability: f64,
    /// Gaussian noise added to every coordinate each step, in units of the step size.
    /// Default 0: with noise 0.5 or 1 the accepted grasps' Q1 was lower (README, synthesis).
    pub noise: f64,
    /// Decay of the squared-gradient average.
    pub mu: f64,
    /// Learning rate of the final Adam refinement.
    pub refine_step: f64,
    /// Keep joints inside their limits by clamping after each step.
    pub clamp_joints: bool,
    /// Every this many MALA steps, each object's contacts are re-chosen as the best for the
    /// current pose (Eq. (1)'s minimum over contact sets); 0 only at the end. Default 100
    /// (was 500: more frequent choice raised the accepted grasps' Q1, README).
    pub select_every: usize,
    /// Early stopping: `(step, energy)` checkpoints. A proposal whose energy after `step`
    /// annealing steps is still above `energy` stops there, as it stands (the filter rejects
    /// it), so that its CPU time goes to the next proposal. Each proposal decides on its own
    /// energy, so rows do not depend on batching or threads; checkpoints past the annealing
    /// steps never fire. Default (1,000, 14), (2,000, 8.5), (3,000, 5.2): on the 256 proposals
    /// of `bench synth` the bounds that 98% of the accepted proposals stay under; over three
    /// seed sets they stop 34% of all proposals, cut the steps per proposal from 4,500 to
    /// 3,600 and cost 4% of the accepted ones (README, synthesis). Empty: every proposal
    /// runs every step (left out of the stage key).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub stop_above: Vec<(usize, f64)>,
}

impl Default for Schedule {
    fn default() -> Self {
        Schedule {
            step: 0.005,
            step_decay: 0.95,
            step_period: 100,
            temperature: 8.0,
            temp_decay: 0.95,
            temp_period: 50,
            switch_probability: 0.25,
            noise: 0.0,
            mu: 0.98,
            refine_step: 0.0005,
            clamp_joints: true,
            select_every: 100,
            stop_above: vec![(1000, 14.0), (2000, 8.5), (3000, 5.2)],
        }
    }
}

/// One proposal being optimised.
#[derive(Debug, Clone)]
pub struct Proposal {
    /// Hand state [p, rot6d, q].
    pub state: Vec<f64>,
    /// Contact candidate indices, `per_object` per object.
    pub contacts: Vec<u16>,
    /// Energy at `state`.
    pub terms: Terms,
    grad: Vec<f64>,
    ema: Vec<f64>,
    /// Steps taken.
    pub steps: usize,
    /// Accepted MALA steps.
    pub accepted: usize,
    /// Per step taken: the energy after it and whether it was accepted.
    pub trace: Vec<(f32, bool)>,
    /// Stopped early by `Schedule::stop_above`.
    pub stopped: bool,
}

impl Proposal {
    /// A proposal at `state` with `contacts`, evaluated.
    pub fn new(eval: &mut Evaluator<'_>, state: Vec<f64>, contacts: Vec<u16>) -> Proposal {
        let mut grad = vec![0.0; state.len()];
        let terms = eval.evaluate(&state, &contacts, Some(&mut grad));
        let ema = grad.iter().map(|g| g * g).collect();
        Proposal {
            state,
            contacts,
            terms,
            grad,
            ema,
            steps: 0,
            accepted: 0,
            trace: Vec::new(),
            stopped: false,
        }
    }
}

/// Runs `steps` steps (the first `mala_steps` annealed Langevin, then Adam), drawing random
/// numbers from `rng`; `n_candidates` is the size of the contact candidate pool and
/// `limits` the joint limits (clamped to when the schedule says so).
#[allow(clippy::too_many_arguments)]
pub fn optimize(
    eval: &mut Evaluator<'_>,
    p: &mut Proposal,
    sched: &Schedule,
    steps: usize,
    mala_steps: usize,
    n_objects: usize,
    n_candidates: usize,
    limits: &[(f64, f64)],
    rng: &mut Rng,
) {
    let n = p.state.len();
    let clamp = |s: &mut [f64]| {
        if sched.clamp_joints {
            for (v, (lo, hi)) in s[9..].iter_mut().zip(limits) {
                *v = v.clamp(*lo, *hi);
            }
        }
    };
    clamp(&mut p.state);
    let per = p.contacts.len() / n_objects.max(1);
    let mut new_state = vec![0.0; n];
    let mut new_grad = vec![0.0; n];
    let mut new_contacts = p.contacts.clone();
    for t in 0..mala_steps.min(steps) {
        let s = sched.step * sched.step_decay.powi((t / sched.step_period.max(1)) as i32);
        let temp = sched.temperature * sched.temp_decay.powi((t / sched.temp_period.max(1)) as i32);
        for i in 0..n {
            p.ema[i] = sched.mu * p.ema[i] + (1.0 - sched.mu) * p.grad[i] * p.grad[i];
            let mut v = p.state[i] - s * p.grad[i] / (p.ema[i].sqrt() + 1e-8);
            if sched.noise > 0.0 {
                v += sched.noise * s * rng.normal();
            }
            new_state[i] = v;
        }
        clamp(&mut new_state);
        new_contacts.copy_from_slice(&p.contacts);
        for j in 0..n_objects {
            if rng.uniform() < sched.switch_probability {
                let k = rng.below(per as u64) as usize;
                new_contacts[j * per + k] = rng.below(n_candidates as u64) as u16;
            }
        }
        new_grad.iter_mut().for_each(|g| *g = 0.0);
        let terms = eval.evaluate(&new_state, &new_contacts, Some(&mut new_grad));
        let accept = terms.total.is_finite()
            && (terms.total <= p.terms.total
                || rng.uniform() < ((p.terms.total - terms.total) / temp).exp());
        if accept {
            p.state.copy_from_slice(&new_state);
            p.contacts.copy_from_slice(&new_contacts);
            p.grad.copy_from_slice(&new_grad);
            p.terms = terms;
            p.accepted += 1;
        }
        p.trace.push((p.terms.total as f32, accept));
        p.steps += 1;
        if sched.select_every > 0 && (t + 1) % sched.select_every == 0 {
            choose_contacts(eval, p, n_objects, n_candidates);
        }
        if sched
            .stop_above
            .iter()
            .any(|&(at, bound)| at == t + 1 && p.terms.total > bound)
        {
            p.stopped = true;
            return;
        }
    }
    // Eq. (1) takes, for each object, the contacts that minimise its force-closure error:
    // choose them by coordinate descent over the candidates at the final pose.
    choose_contacts(eval, p, n_objects, n_candidates);
    // Adam refinement on fixed contacts, monotone.
    let refine = steps.saturating_sub(mala_steps);
    if refine == 0 {
        return;
    }
    let (b1, b2) = (0.9f64, 0.999f64);
    let mut m = vec![0.0; n];
    let mut v = vec![0.0; n];
    // A rejected step halves the rate, an accepted one lets it grow back.
    let mut lr = sched.refine_step;
    for t in 1..=refine {
        for i in 0..n {
            m[i] = b1 * m[i] + (1.0 - b1) * p.grad[i];
            v[i] = b2 * v[i] + (1.0 - b2) * p.grad[i] * p.grad[i];
            let mh = m[i] / (1.0 - b1.powi(t as i32));
            let vh = v[i] / (1.0 - b2.powi(t as i32));
            new_state[i] = p.state[i] - lr * mh / (vh.sqrt() + 1e-8);
        }
        clamp(&mut new_state);
        new_grad.iter_mut().for_each(|g| *g = 0.0);
        let terms = eval.evaluate(&new_state, &p.contacts, Some(&mut new_grad));
        let accept = terms.total.is_finite() && terms.total <= p.terms.total;
        if accept {
            p.state.copy_from_slice(&new_state);
            p.grad.copy_from_slice(&new_grad);
            p.terms = terms;
            lr = (lr * 1.2).min(sched.refine_step);
        } else {
            lr *= 0.5;
        }
        p.trace.push((p.terms.total as f32, accept));
        p.steps += 1;
    }
    choose_contacts(eval, p, n_objects, n_candidates);
}

/// Eq. (1)'s minimum over contact sets at the proposal's state ([`select_contacts`]): kept
/// when the energy does not rise.
fn choose_contacts(
    eval: &mut Evaluator<'_>,
    p: &mut Proposal,
    n_objects: usize,
    n_candidates: usize,
) {
    select_contacts(
        eval,
        &p.state,
        &mut p.contacts,
        &mut p.terms,
        &mut p.grad,
        n_objects,
        n_candidates,
    );
}

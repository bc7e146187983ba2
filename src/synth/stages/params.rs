//! The parameters of `synthesize` ([`SynthParams`]), their defaults and their checks, and
//! the placements they select.

use std::sync::Arc;

use arrow_array::RecordBatch;
use serde::{Deserialize, Serialize};

use super::super::filter::Thresholds;
use super::super::init::InitOptions;
use super::super::mala::Schedule;
use crate::energy::{DEFAULT_CONTACTS_PER_OBJECT, EnergyOptions, Weights};
use crate::hand::HandError;
use crate::object::{MAX_OBJECTS, PlacementRow, decode_placements};
use crate::pipeline::{ParamError, StageError};
use crate::scene::{
    DEFAULT_CONTACTS_PER_LINK, DEFAULT_OBJECT_POINTS, DEFAULT_PEN_POINTS, HandSetup, synthesis_hand,
};

/// Parameters of `synthesize`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SynthParams {
    /// `"shadow"` (built in) or the path of a URDF (with its sidecar `.toml`).
    pub hand: String,
    /// Proposals per placement; with `accepted_per_combo`, the most per placement.
    pub proposals: usize,
    /// A target of accepted grasps per combination instead of a fixed number of proposals:
    /// each placement of a combination takes an equal share and optimises proposals until
    /// that many are accepted (by `accept`) or `proposals` are spent. Left out of the stage
    /// key when unset.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub accepted_per_combo: Option<usize>,
    /// The thresholds that count a proposal as accepted towards `accepted_per_combo`: the
    /// `filter` stage's defaults unless set (set them to the filter's own when it has
    /// others). Left out of the stage key when unset.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub accept: Option<Thresholds>,
    /// Optimisation steps in all.
    pub steps: usize,
    /// Of which annealed Langevin (MALA) steps; the rest is Adam refinement.
    pub mala_steps: usize,
    /// Contacts per object (3 or 4 in the field).
    pub contacts_per_object: usize,
    /// Hand penetration points.
    pub pen_points: usize,
    /// Object surface points tested against the hand.
    pub object_points: usize,
    /// Contact candidates per link.
    pub contacts_per_link: usize,
    /// Energy weights.
    pub weights: Weights,
    /// Force-closure margin (the reference release uses 0.2): the energy and the stored
    /// `e_fc_objects` are relu(E_FC - margin), so the filter's `fc_max` bounds the excess of
    /// E_FC over the margin, not E_FC itself.
    pub fc_margin: f64,
    /// Keypoints of different fingers closer than this count as self-penetration (m).
    pub spen_distance: f64,
    /// Torque arms of the force-closure error divided by the object radius (the default:
    /// dimensionless torques, as Q1 takes them, so the filter's `fc_max` bounds torque
    /// imbalance as much as force imbalance). false: torques about the centre of mass in
    /// metres, as the reference implementation does; their part of E_FC is then about 1e-3
    /// of the force part and the filter tests force balance only.
    pub fc_normalize_torque: bool,
    /// Step and temperature schedules.
    pub schedule: Schedule,
    /// Initialisation.
    pub init: InitOptions,
    /// Only placements with these object counts (empty: all).
    pub n_objects: Vec<usize>,
    /// Only placements of these splits (empty: all).
    pub splits: Vec<String>,
    /// Only placements of these combinations, by combo id such as "cube+pear" (empty: all).
    pub combos: Vec<String>,
    /// Only the first this many placements of each combination.
    pub max_per_combo: Option<usize>,
    /// Also write the output `synthesis_log` (table of that name unless renamed): per shard
    /// and step, the proposals' mean and median energy and the share of accepted steps.
    /// Off by default, so several synthesize stages in one pipeline need no renaming, and
    /// left out of the stage key when off.
    #[serde(skip_serializing_if = "is_false")]
    pub log: bool,
}

fn is_false(b: &bool) -> bool {
    !*b
}

impl Default for SynthParams {
    fn default() -> Self {
        let energy = EnergyOptions::default();
        SynthParams {
            hand: "shadow".into(),
            proposals: 64,
            accepted_per_combo: None,
            accept: None,
            steps: 4500,
            mala_steps: 4000,
            contacts_per_object: DEFAULT_CONTACTS_PER_OBJECT,
            pen_points: DEFAULT_PEN_POINTS,
            object_points: DEFAULT_OBJECT_POINTS,
            contacts_per_link: DEFAULT_CONTACTS_PER_LINK,
            weights: energy.weights,
            fc_margin: energy.fc_margin,
            spen_distance: energy.spen_distance,
            fc_normalize_torque: energy.fc_normalize_torque,
            schedule: Schedule::default(),
            init: InitOptions::default(),
            n_objects: Vec::new(),
            splits: Vec::new(),
            combos: Vec::new(),
            max_per_combo: None,
            log: false,
        }
    }
}

impl SynthParams {
    /// The prepared hand, built once per process for the same settings.
    pub fn hand_setup(&self) -> Result<Arc<HandSetup>, HandError> {
        HandSetup::shared(&self.hand, self.pen_points, self.contacts_per_link)
    }

    /// The synthesis energy's options (weights, margin, torque convention).
    pub fn energy_options(&self) -> EnergyOptions {
        EnergyOptions {
            weights: self.weights,
            fc_margin: self.fc_margin,
            spen_distance: self.spen_distance,
            fc_normalize_torque: self.fc_normalize_torque,
            pull: None,
        }
    }
}

pub(super) fn check_params(p: &SynthParams) -> Result<(), ParamError> {
    let count = ParamError::check_count;
    let closed = ParamError::check_closed;
    let above = ParamError::check_above;
    count("proposals", p.proposals, 1, 100_000)?;
    if let Some(target) = p.accepted_per_combo {
        count("accepted_per_combo", target, 1, 10_000_000)?;
    }
    if let Some(t) = &p.accept {
        if p.accepted_per_combo.is_none() {
            return Err(ParamError::new(
                "accept",
                "counts accepted proposals towards accepted_per_combo, which is not set",
            ));
        }
        t.validate()
            .map_err(|(f, m)| ParamError::new(&format!("accept.{f}"), m))?;
        if t.min_q1.is_some() {
            return Err(ParamError::new(
                "accept.min_q1",
                "Q1 is measured by stage `metrics`, after synthesis: set min_q1 on a `filter` stage with a `metrics` input",
            ));
        }
    }
    count("steps", p.steps, 1, 1_000_000)?;
    if p.mala_steps > p.steps {
        return Err(ParamError::new(
            "mala_steps",
            format!("must not exceed steps ({} > {})", p.mala_steps, p.steps),
        ));
    }
    count("contacts_per_object", p.contacts_per_object, 1, 8)?;
    count("pen_points", p.pen_points, 10, 20_000)?;
    count("object_points", p.object_points, 1, 4096)?;
    count("contacts_per_link", p.contacts_per_link, 1, 64)?;
    let w = &p.weights;
    for (name, v) in [
        ("weights.fc", w.fc),
        ("weights.dis", w.dis),
        ("weights.pen", w.pen),
        ("weights.table", w.table),
        ("weights.spen", w.spen),
        ("weights.joints", w.joints),
    ] {
        closed(name, v, 0.0, 1e6)?;
    }
    if w.fc == 0.0 && w.dis == 0.0 && w.pen == 0.0 {
        return Err(ParamError::new(
            "weights",
            "fc, dis and pen are all 0: nothing would pull the hand to a grasp",
        ));
    }
    closed("fc_margin", p.fc_margin, 0.0, 1.0)?;
    closed("spen_distance", p.spen_distance, 0.0, 0.05)?;
    let s = &p.schedule;
    above("schedule.step", s.step, 0.0, 0.1)?;
    above("schedule.step_decay", s.step_decay, 0.0, 1.0)?;
    above("schedule.temperature", s.temperature, 0.0, 1e6)?;
    above("schedule.temp_decay", s.temp_decay, 0.0, 1.0)?;
    count("schedule.step_period", s.step_period, 1, 1_000_000)?;
    count("schedule.temp_period", s.temp_period, 1, 1_000_000)?;
    closed(
        "schedule.switch_probability",
        s.switch_probability,
        0.0,
        1.0,
    )?;
    closed("schedule.noise", s.noise, 0.0, 10.0)?;
    if !(0.0..1.0).contains(&s.mu) {
        return Err(ParamError::new(
            "schedule.mu",
            format!("must be in [0, 1), got {}", s.mu),
        ));
    }
    above("schedule.refine_step", s.refine_step, 0.0, 0.1)?;
    count("schedule.select_every", s.select_every, 0, 1_000_000)?;
    for (i, &(at, bound)) in s.stop_above.iter().enumerate() {
        let field = format!("schedule.stop_above[{i}]");
        if at == 0 {
            return Err(ParamError::new(
                &field,
                "step 0 is before the first step: checkpoints count annealing steps from 1",
            ));
        }
        if !(bound.is_finite() && bound >= 0.0) {
            return Err(ParamError::new(
                &field,
                format!("energy bound {bound} must be finite and at least 0"),
            ));
        }
    }
    let i = &p.init;
    above("init.standoff_min", i.standoff_min, 0.0, 1.0)?;
    if !(i.standoff_max.is_finite() && i.standoff_max >= i.standoff_min && i.standoff_max <= 1.0) {
        return Err(ParamError::new(
            "init.standoff_max",
            format!(
                "must be in [init.standoff_min, 1] m, got {}",
                i.standoff_max
            ),
        ));
    }
    closed("init.max_tilt_deg", i.max_tilt_deg, 0.0, 90.0)?;
    above("init.joint_fraction", i.joint_fraction, 0.0, 1.0)?;
    if p.max_per_combo == Some(0) {
        return Err(ParamError::new(
            "max_per_combo",
            "must be at least 1 (leave it out for all placements)",
        ));
    }
    if let Some(bad) = p.combos.iter().find(|c| c.trim().is_empty()) {
        return Err(ParamError::new(
            "combos",
            format!("{bad:?} is not a combination (names joined by '+', e.g. \"cube+pear\")"),
        ));
    }
    if let Some(bad) = p.n_objects.iter().find(|&&n| n == 0 || n > MAX_OBJECTS) {
        return Err(ParamError::new(
            "n_objects",
            format!("{bad} is not in 1..={MAX_OBJECTS}"),
        ));
    }
    crate::object::check_splits("splits", &p.splits, true)?;
    let model = synthesis_hand(&p.hand).map_err(|e| ParamError::new("hand", e.to_string()))?;
    let cands = model.contact_candidates(p.contacts_per_link).len();
    if cands == 0 || cands > u16::MAX as usize {
        return Err(ParamError::new(
            "hand",
            format!("the hand has {cands} contact candidates"),
        ));
    }
    Ok(())
}

/// The code version of `synthesize` (its rows depend on it).
// 2: grasp ids include the stage id (unique across stages of one dataset).
// 3: the hand_hash column.
pub(super) const CODE_VERSION: u32 = 3;

/// The placements of `batches` that the stage's filters (object counts, splits,
/// combinations, the first placements of each) let through.
pub(super) fn placements_matching(
    batches: &[RecordBatch],
    p: &SynthParams,
) -> Result<Vec<PlacementRow>, StageError> {
    let mut out = Vec::new();
    for b in batches {
        out.extend(decode_placements(b)?.into_iter().filter(|pl| {
            (p.n_objects.is_empty() || p.n_objects.contains(&pl.bodies.len()))
                && (p.splits.is_empty() || p.splits.contains(&pl.split))
                && (p.combos.is_empty() || p.combos.contains(&pl.combo))
                && p.max_per_combo.is_none_or(|m| pl.index < m)
        }));
    }
    Ok(out)
}

/// Refuses a `combos`, `splits` or `n_objects` entry that no placement of `batches` (the
/// whole input) has: a typo would otherwise select nothing and synthesize no grasp, silently.
pub(super) fn check_names(batches: &[RecordBatch], p: &SynthParams) -> Result<(), StageError> {
    let mut combos = std::collections::BTreeSet::new();
    let mut splits = std::collections::BTreeSet::new();
    let mut counts = std::collections::BTreeSet::new();
    for b in batches {
        for pl in decode_placements(b)? {
            counts.insert(pl.bodies.len().to_string());
            combos.insert(pl.combo);
            splits.insert(pl.split);
        }
    }
    let wanted_counts: Vec<String> = p.n_objects.iter().map(|n| n.to_string()).collect();
    for (field, what, wanted, known) in [
        ("combos", "combination", &p.combos, &combos),
        ("splits", "split", &p.splits, &splits),
        ("n_objects", "object count", &wanted_counts, &counts),
    ] {
        if let Some(name) = wanted.iter().find(|w| !known.contains(*w)) {
            let known: Vec<&str> = known.iter().map(String::as_str).collect();
            return Err(StageError::UnknownName {
                field,
                what,
                name: name.clone(),
                known: format!("the placements have: {}", known.join(", ")),
            });
        }
    }
    Ok(())
}

//! `synthesize` towards a target of accepted grasps per combination
//! (`accepted_per_combo`): each placement of a combination owns an equal share of the
//! target (its quota), and its proposals 0, 1, 2, ... are optimised in rounds until the
//! accepted ones among them reach the quota (or `proposals`, the most per placement, are
//! spent). The rows kept are the shortest prefix of proposals that reaches the quota, so
//! they depend on nothing but the parameters and the seed: not on rounds, threads or
//! shards. A proposal counts as accepted by the filter's verdict on its stored columns
//! ([`accepted_rows`], the test `filter` applies), under `accept` (the filter's defaults
//! unless set).
//!
//! A rerun with another target extends what the stage committed before instead of starting
//! again ([`Previous`]): rows of the previous output whose parameters differed only in the
//! target and the per-placement maximum are copied, as they are, for the proposals they
//! cover; only the missing proposals are computed.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex, OnceLock};

use arrow_array::{Array, Int32Array, RecordBatch, UInt64Array};

use super::super::filter::Thresholds;
use super::SynthParams;
use super::filter::row_measures;
use super::params::{CODE_VERSION, placements_matching};
use crate::object::PlacementRow;
use crate::pipeline::{ShardContext, StageError};

/// The quota of each of `placements` (this shard's): the target split evenly, rounded up,
/// over the placements of its combination in the whole input (after the stage's filters).
pub(super) fn quotas(
    ctx: &ShardContext<'_>,
    p: &SynthParams,
    placements: &[PlacementRow],
    target: usize,
) -> Result<Vec<usize>, StageError> {
    let input = ctx.input("placements")?;
    let all = placements_matching(&input.read_all()?, p)?;
    let mut per_combo: BTreeMap<&str, usize> = BTreeMap::new();
    for pl in &all {
        *per_combo.entry(pl.combo.as_str()).or_default() += 1;
    }
    Ok(placements
        .iter()
        .map(|pl| target.div_ceil(per_combo.get(pl.combo.as_str()).copied().unwrap_or(1)))
        .collect())
}

/// The filter's verdict on each row of a grasps batch, from its stored (float32) columns:
/// exactly what stage `filter` decides for them.
pub(super) fn accepted_rows(b: &RecordBatch, t: &Thresholds) -> Result<Vec<bool>, StageError> {
    Ok(row_measures(b)?
        .iter()
        .map(|m| t.judge(m).is_none())
        .collect())
}

/// The rows this stage committed before that this run may take as they are: by
/// (placement id, proposal), the batch and row that hold them.
pub(super) struct Previous {
    /// The previous output's batches.
    pub batches: Arc<Vec<RecordBatch>>,
    /// Where each (placement id, proposal) row is.
    pub rows: HashMap<(u64, i32), (usize, usize)>,
}

/// The canonical parameters without those a previous row does not depend on.
fn row_params(v: &serde_json::Value) -> serde_json::Value {
    let mut v = v.clone();
    if let Some(m) = v.as_object_mut() {
        for k in ["accepted_per_combo", "proposals", "accept"] {
            m.remove(k);
        }
    }
    v
}

/// The previous output's rows when they were made exactly as this run would make them: the
/// same kind, code version, seed, inputs and parameters but the target, the per-placement
/// maximum and the counting thresholds; `None` otherwise (or with `log` on, whose traces
/// are not stored with the rows).
pub(super) fn previous(
    ctx: &ShardContext<'_>,
    p: &SynthParams,
) -> Result<Option<Previous>, StageError> {
    let Some(prev) = ctx.previous_output("grasps") else {
        return Ok(None);
    };
    let rec = &prev.record;
    let now = serde_json::to_value(p).expect("parameters serialise");
    let same_inputs = ["placements", "objects"].iter().all(|slot| {
        match (ctx.input(slot), rec.inputs.get(*slot)) {
            (Ok(i), Some(r)) => i.version == r.version,
            _ => false,
        }
    });
    if p.log
        || rec.kind != "synthesize"
        || rec.code_version != CODE_VERSION
        || rec.seed != ctx.pipeline_seed
        || !same_inputs
        || row_params(&rec.params) != row_params(&now)
    {
        return Ok(None);
    }
    // Read once per process however many shards ask (the table is read whole).
    static CACHE: OnceLock<Mutex<HashMap<String, Arc<Vec<RecordBatch>>>>> = OnceLock::new();
    let cache = CACHE.get_or_init(Default::default);
    let key = format!("{}|{}", prev.table.dir, prev.table.version);
    let cached = cache.lock().expect("not poisoned").get(&key).cloned();
    let batches = match cached {
        Some(b) => b,
        None => {
            let b = Arc::new(prev.table.read_all()?);
            cache.lock().expect("not poisoned").insert(key, b.clone());
            b
        }
    };
    let mut rows = HashMap::new();
    for (bi, b) in batches.iter().enumerate() {
        let ids = b
            .column_by_name("placement_id")
            .and_then(|c| c.as_any().downcast_ref::<UInt64Array>())
            .ok_or_else(|| StageError::column("grasps", "placement_id", "UInt64"))?;
        let props = b
            .column_by_name("proposal")
            .and_then(|c| c.as_any().downcast_ref::<Int32Array>())
            .ok_or_else(|| StageError::column("grasps", "proposal", "Int32"))?;
        for r in 0..b.num_rows() {
            rows.insert((ids.value(r), props.value(r)), (bi, r));
        }
    }
    Ok(Some(Previous { batches, rows }))
}

/// The length of the shortest prefix of `verdicts` with `quota` accepted ones (all of them
/// when there are fewer).
pub(super) fn prefix_reaching(verdicts: &[bool], quota: usize) -> usize {
    if quota == 0 {
        return 0;
    }
    let mut accepted = 0;
    for (k, &ok) in verdicts.iter().enumerate() {
        accepted += usize::from(ok);
        if accepted == quota {
            return k + 1;
        }
    }
    verdicts.len()
}

/// How many more proposals a placement should try in its next round: enough for the
/// accepted ones it still needs at the yield seen so far (an optimistic 0.6 before there is
/// one), 5% over, at least 8, and never past `max` in all.
pub(super) fn next_round(done: usize, accepted: usize, quota: usize, max: usize) -> usize {
    if accepted >= quota || done >= max {
        return 0;
    }
    let yield_seen = if done >= 16 {
        (accepted as f64 / done as f64).max(0.05)
    } else {
        0.6
    };
    let want = ((quota - accepted) as f64 * 1.05 / yield_seen).ceil() as usize;
    want.max(8).min(max - done)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_prefix_ends_at_the_quota_th_accepted_proposal() {
        let v = [false, true, false, true, true, false];
        assert_eq!(prefix_reaching(&v, 1), 2);
        assert_eq!(prefix_reaching(&v, 2), 4);
        assert_eq!(prefix_reaching(&v, 3), 5);
        assert_eq!(prefix_reaching(&v, 4), 6);
        assert_eq!(prefix_reaching(&v, 0), 0);
    }

    #[test]
    fn rounds_aim_at_the_quota_and_stop_at_the_maximum() {
        assert_eq!(next_round(0, 0, 60, 1000), 105);
        assert_eq!(next_round(100, 50, 60, 1000), 21);
        assert_eq!(next_round(100, 60, 60, 1000), 0);
        assert_eq!(next_round(990, 10, 60, 1000), 10);
        assert_eq!(next_round(1000, 10, 60, 1000), 0);
        // A hopeless placement (no yield yet) still moves on in steps of at least 8.
        assert_eq!(next_round(100, 0, 1, 1000), 21);
        assert_eq!(next_round(100, 99, 100, 1000), 8);
    }
}

//! Which grasps make the training set, and the statistics its keypoints are normalised by.
//!
//! Near-duplicates: within one placement, grasps are taken in order of rising energy and a
//! grasp is dropped when the mean distance between its keypoints and those of a grasp
//! already kept is below `dedup_m`. Balance: at most `cap` grasps per combination, taken
//! round-robin over the combination's placements (each placement's in order of rising
//! energy), so one placement with many grasps does not crowd out the others. Ties in energy
//! are broken by grasp id: the selection does not depend on row order.

use std::collections::BTreeMap;

/// A grasp that may join the training set.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// Grasp id (breaks energy ties).
    pub id: u64,
    /// Its placement.
    pub placement: u64,
    /// Its combination.
    pub combo: String,
    /// Its total energy (lower first).
    pub energy: f64,
    /// Its keypoints, x y z each (m).
    pub keypoints: Vec<f32>,
}

/// Mean distance between two keypoint vectors (x y z each).
fn mean_distance(a: &[f32], b: &[f32]) -> f64 {
    let n = a.len() / 3;
    (0..n)
        .map(|k| {
            (0..3)
                .map(|c| f64::from(a[3 * k + c] - b[3 * k + c]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .sum::<f64>()
        / n.max(1) as f64
}

/// The indices of `cands` kept (ascending), after near-duplicate removal within each
/// placement (`dedup_m`, 0: none) and a cap per combination (`None`: no cap).
pub fn select(cands: &[Candidate], dedup_m: f64, cap: Option<usize>) -> Vec<usize> {
    let mut by_placement: BTreeMap<(&str, u64), Vec<usize>> = BTreeMap::new();
    for (i, c) in cands.iter().enumerate() {
        by_placement
            .entry((c.combo.as_str(), c.placement))
            .or_default()
            .push(i);
    }
    let mut by_combo: BTreeMap<&str, Vec<Vec<usize>>> = BTreeMap::new();
    for ((combo, _), mut idx) in by_placement {
        idx.sort_by(|&a, &b| {
            cands[a]
                .energy
                .total_cmp(&cands[b].energy)
                .then(cands[a].id.cmp(&cands[b].id))
        });
        let mut kept: Vec<usize> = Vec::new();
        for i in idx {
            let dup = dedup_m > 0.0
                && kept
                    .iter()
                    .any(|&k| mean_distance(&cands[i].keypoints, &cands[k].keypoints) < dedup_m);
            if !dup {
                kept.push(i);
            }
        }
        by_combo.entry(combo).or_default().push(kept);
    }
    let mut out = Vec::new();
    for (_, placements) in by_combo {
        let limit = cap.unwrap_or(usize::MAX);
        let mut taken = 0;
        let mut round = 0;
        while taken < limit {
            let mut any = false;
            for p in &placements {
                if taken < limit
                    && let Some(&i) = p.get(round)
                {
                    out.push(i);
                    taken += 1;
                    any = true;
                }
            }
            if !any {
                break;
            }
            round += 1;
        }
    }
    out.sort_unstable();
    out
}

/// Per-coordinate mean and standard deviation of the training keypoints.
#[derive(Debug, Clone, PartialEq)]
pub struct KeypointStats {
    /// Grasps counted.
    pub count: usize,
    /// Mean of each coordinate (m).
    pub mean: Vec<f64>,
    /// Population standard deviation of each coordinate (m); at least 1e-6 so that
    /// normalising never divides by zero.
    pub std: Vec<f64>,
}

/// The statistics of keypoint vectors of one length.
pub fn keypoint_stats<'a>(kps: impl Iterator<Item = &'a [f32]>) -> KeypointStats {
    let mut count = 0usize;
    let mut sum: Vec<f64> = Vec::new();
    let mut sq: Vec<f64> = Vec::new();
    for k in kps {
        if sum.is_empty() {
            sum = vec![0.0; k.len()];
            sq = vec![0.0; k.len()];
        }
        for (i, v) in k.iter().enumerate() {
            sum[i] += f64::from(*v);
            sq[i] += f64::from(*v) * f64::from(*v);
        }
        count += 1;
    }
    let n = count.max(1) as f64;
    let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
    let std = sq
        .iter()
        .zip(&mean)
        .map(|(s, m)| (s / n - m * m).max(0.0).sqrt().max(1e-6))
        .collect();
    KeypointStats { count, mean, std }
}

//! What the generator learns from and is conditioned on, without the network: the
//! normalisation of the hand representation (keypoints or joint values), the object
//! conditions of a placement (grouped clouds and instance indices), and training batches
//! drawn by a seeded stream (placements of one object count, grasps of each placement).

use serde::{Deserialize, Serialize};

use super::cloud::{Grouping, GroupingSpec, group};
use crate::math::Rng;

/// What the denoiser denoises (Table IIa: keypoints, or the hand state directly).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Output {
    /// The hand's keypoints (x y z each) in the placement frame; IK gives the state.
    Keypoints,
    /// The hand state `[p, rot6d, q]` itself.
    Joints,
}

/// The affine maps between stored values and the network's: per value `(v - mean) / std`,
/// and for positions the Cartesian frame shared by hand tokens and object points,
/// `(x - centre) / scale` (one scale for all axes, so geometry is kept).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalisation {
    /// What the values are.
    pub output: Output,
    /// Per value mean.
    pub mean: Vec<f32>,
    /// Per value standard deviation (> 0).
    pub std: Vec<f32>,
    /// Centre of the Cartesian frame (m).
    pub centre: [f32; 3],
    /// Its scale (m per unit).
    pub scale: f32,
    /// The map under which the diffusion's noise is shaped like the data (`None`:
    /// isotropic noise on the normalised values).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shaping: Option<Shaping>,
}

/// A linear change of coordinates for the diffusion, z = W u of the normalised values u,
/// that shapes the noise like the data where the data hardly varies. With the eigenpairs
/// (lambda_j, v_j) of the values' second-moment matrix and lambda-bar their mean,
/// W = sum_j w_j v_j v_j^T with w_j = sqrt(lambda-bar / clamp(lambda_j, floor lambda-bar,
/// lambda-bar)): directions of at least average variance are left alone (so is the
/// signal-to-noise ratio that tells grasps apart), the others are stretched to average
/// variance, so isotropic noise in z is noise in u that is small exactly where the training
/// grasps are constrained (bone lengths, joint axes: off the hand's manifold) — a
/// data-dependent prior in the manner of Lee et al. 2022 (PriorGrad). A sample's last steps
/// then leave little that the IK cannot absorb. `floor` bounds the stretch (at most
/// 1/sqrt(floor)).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Shaping {
    /// W, `dim x dim` row-major.
    pub white: Vec<f32>,
    /// W^-1, `dim x dim` row-major.
    pub colour: Vec<f32>,
}

impl Shaping {
    /// The shaping of `dim`-value examples (network values; only their first `dim` are
    /// used), or `None` when there are none.
    pub fn fit(examples: &[Example], dim: usize, floor: f64) -> Option<Shaping> {
        if examples.is_empty() || dim == 0 {
            return None;
        }
        let mut m = nalgebra::DMatrix::<f64>::zeros(dim, dim);
        for e in examples {
            let u =
                nalgebra::DVector::from_iterator(dim, e.x0[..dim].iter().map(|v| f64::from(*v)));
            m += &u * u.transpose();
        }
        m /= examples.len() as f64;
        let eig = nalgebra::SymmetricEigen::new(m);
        let mean = eig.eigenvalues.iter().map(|l| l.max(0.0)).sum::<f64>() / dim as f64;
        if mean <= 0.0 {
            return None;
        }
        let stretch: Vec<f64> = eig
            .eigenvalues
            .iter()
            .map(|l| (mean / l.clamp(floor * mean, mean)).sqrt())
            .collect();
        let v = &eig.eigenvectors;
        let map = |f: &dyn Fn(f64) -> f64| -> Vec<f32> {
            let d = nalgebra::DMatrix::from_diagonal(&nalgebra::DVector::from_iterator(
                dim,
                stretch.iter().map(|w| f(*w)),
            ));
            let w = v * d * v.transpose();
            (0..dim)
                .flat_map(|r| (0..dim).map(move |c| (r, c)))
                .map(|(r, c)| w[(r, c)] as f32)
                .collect()
        };
        Some(Shaping {
            white: map(&|w| w),
            colour: map(&|w| 1.0 / w),
        })
    }
}

/// `m x` for a `d x d` row-major `m` on the first `d` values of `x` (the rest, padding,
/// unchanged).
fn apply(m: &[f32], d: usize, x: &[f32]) -> Vec<f32> {
    let mut out = x.to_vec();
    for (r, o) in out.iter_mut().take(d).enumerate() {
        let row = &m[r * d..(r + 1) * d];
        *o = row.iter().zip(&x[..d]).map(|(a, b)| a * b).sum();
    }
    out
}

impl Normalisation {
    /// For keypoints with per-coordinate `mean` / `std` (x y z per keypoint): the Cartesian
    /// frame is the mean keypoint and the pooled standard deviation about it.
    pub fn keypoints(mean: &[f32], std: &[f32]) -> Normalisation {
        let k = (mean.len() / 3).max(1);
        let mut centre = [0f32; 3];
        for (i, m) in mean.iter().enumerate() {
            centre[i % 3] += m / k as f32;
        }
        let var: f32 = (0..mean.len())
            .map(|i| std[i] * std[i] + (mean[i] - centre[i % 3]).powi(2))
            .sum::<f32>()
            / mean.len().max(1) as f32;
        Normalisation {
            output: Output::Keypoints,
            mean: mean.to_vec(),
            std: std.iter().map(|s| s.max(1e-6)).collect(),
            centre,
            scale: var.sqrt().max(1e-3),
            shaping: None,
        }
    }

    /// For hand states: per-value mean and std of `states`; the Cartesian frame from the
    /// given keypoint statistics (object points only).
    pub fn joints(states: &[Vec<f64>], kp_mean: &[f32], kp_std: &[f32]) -> Normalisation {
        let frame = Normalisation::keypoints(kp_mean, kp_std);
        let d = states.first().map_or(0, Vec::len);
        let n = states.len().max(1) as f64;
        let mean: Vec<f64> = (0..d)
            .map(|j| states.iter().map(|s| s[j]).sum::<f64>() / n)
            .collect();
        let std: Vec<f32> = (0..d)
            .map(|j| {
                let v = states.iter().map(|s| (s[j] - mean[j]).powi(2)).sum::<f64>() / n;
                (v.sqrt() as f32).max(1e-3)
            })
            .collect();
        Normalisation {
            output: Output::Joints,
            mean: mean.iter().map(|m| *m as f32).collect(),
            std,
            centre: frame.centre,
            scale: frame.scale,
            shaping: None,
        }
    }

    /// Values per grasp.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Hand tokens (three values each, the last zero-padded).
    pub fn tokens(&self) -> usize {
        self.dim().div_ceil(3)
    }

    /// Stored values -> network values (`tokens * 3`, padded).
    pub fn encode(&self, v: &[f32]) -> Vec<f32> {
        let mut out = vec![0f32; 3 * self.tokens()];
        for i in 0..self.dim() {
            out[i] = (v[i] - self.mean[i]) / self.std[i];
        }
        out
    }

    /// Network values (of one grasp) -> the diffusion's coordinates (see [`Shaping`]).
    pub fn whiten(&self, x: &[f32]) -> Vec<f32> {
        match &self.shaping {
            Some(s) => apply(&s.white, self.dim(), x),
            None => x.to_vec(),
        }
    }

    /// The diffusion's coordinates -> network values (the inverse of [`Self::whiten`]).
    pub fn colour(&self, z: &[f32]) -> Vec<f32> {
        match &self.shaping {
            Some(s) => apply(&s.colour, self.dim(), z),
            None => z.to_vec(),
        }
    }

    /// Values in the diffusion's coordinates, scaled by `data_scale` `k` -> network values.
    pub fn unshaped(&self, z: &[f32], k: f32) -> Vec<f32> {
        self.colour(z).iter().map(|v| v / k).collect()
    }

    /// Network values -> stored values.
    pub fn decode(&self, x: &[f32]) -> Vec<f32> {
        (0..self.dim())
            .map(|i| x[i] * self.std[i] + self.mean[i])
            .collect()
    }

    /// The Cartesian features of the hand tokens of network values `x` (`tokens * 3`): each
    /// keypoint's position in the shared frame; zeros for joint values.
    pub fn hand_frame(&self, x: &[f32]) -> Vec<f32> {
        let mut out = vec![0f32; x.len()];
        if self.output == Output::Keypoints {
            for i in 0..self.dim() {
                let world = x[i] * self.std[i] + self.mean[i];
                out[i] = (world - self.centre[i % 3]) / self.scale;
            }
        }
        out
    }

    /// A point (m, placement frame) in the shared frame.
    pub fn point(&self, p: [f32; 3]) -> [f32; 3] {
        [
            (p[0] - self.centre[0]) / self.scale,
            (p[1] - self.centre[1]) / self.scale,
            (p[2] - self.centre[2]) / self.scale,
        ]
    }
}

/// The object condition of one placement: each object's grouped cloud (shared frame) and
/// its instance index (the same object id, the same index; first appearance order).
#[derive(Debug, Clone, PartialEq)]
pub struct Condition {
    /// Per object slot.
    pub groupings: Vec<Grouping>,
    /// Per object slot.
    pub instance: Vec<usize>,
}

/// Ball radii in metres, turned into the shared frame's units for grouping.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GroupingMetres {
    /// Level-1 centres per object.
    pub c1: usize,
    /// Neighbours per level-1 centre.
    pub n1: usize,
    /// Level-1 radius (m).
    pub r1_m: f32,
    /// Level-2 centres per object: the object's tokens (the paper's N_feat).
    pub c2: usize,
    /// Neighbours per level-2 centre.
    pub n2: usize,
    /// Level-2 radius (m).
    pub r2_m: f32,
}

impl Default for GroupingMetres {
    fn default() -> Self {
        GroupingMetres {
            c1: 128,
            n1: 16,
            r1_m: 0.015,
            c2: 32,
            n2: 8,
            r2_m: 0.03,
        }
    }
}

/// The condition of a placement from its objects' ids and clouds (m, placement frame).
pub fn condition(
    objects: &[(u64, Vec<[f32; 3]>)],
    norm: &Normalisation,
    g: &GroupingMetres,
) -> Condition {
    let spec = GroupingSpec {
        c1: g.c1,
        n1: g.n1,
        r1: g.r1_m / norm.scale,
        c2: g.c2,
        n2: g.n2,
        r2: g.r2_m / norm.scale,
    };
    let mut seen: Vec<u64> = Vec::new();
    let mut instance = Vec::new();
    let mut groupings = Vec::new();
    for (id, pts) in objects {
        let at = seen.iter().position(|s| s == id).unwrap_or_else(|| {
            seen.push(*id);
            seen.len() - 1
        });
        instance.push(at);
        let local: Vec<[f32; 3]> = pts.iter().map(|p| norm.point(*p)).collect();
        groupings.push(group(&local, &spec));
    }
    Condition {
        groupings,
        instance,
    }
}

/// Object ids (1, 2, ... by slot) and surface points (placement frame) of a scene's
/// bodies, as [`condition`] takes them (for benchmarks and tests; the stages read clouds
/// from tables).
pub fn scene_clouds(scene: &crate::scene::Scene) -> Vec<(u64, Vec<[f32; 3]>)> {
    scene
        .bodies
        .iter()
        .enumerate()
        .map(|(k, b)| {
            (
                k as u64 + 1,
                b.surface
                    .iter()
                    .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
                    .collect(),
            )
        })
        .collect()
}

/// One training example: its placement (index into the placements) and network values.
#[derive(Debug, Clone, PartialEq)]
pub struct Example {
    /// The grasp.
    pub grasp_id: u64,
    /// Index of its placement.
    pub placement: usize,
    /// Network values (`tokens * 3`).
    pub x0: Vec<f32>,
}

/// A training batch: `placements` of one object count, `per` examples of each (in order).
#[derive(Debug, Clone, PartialEq)]
pub struct BatchPick {
    /// Placement indices.
    pub placements: Vec<usize>,
    /// Example indices, `per` per placement, placement-major.
    pub examples: Vec<usize>,
    /// Timestep per example.
    pub t: Vec<usize>,
    /// Standard normal noise per example value.
    pub noise: Vec<f32>,
}

/// Draws training batches: an object count with probability proportional to its examples,
/// `placements` placements of it (with replacement) and `per` examples of each.
#[derive(Debug, Clone)]
pub struct Sampler {
    by_count: Vec<(usize, Vec<usize>)>,
    of_placement: Vec<Vec<usize>>,
    weights: Vec<f64>,
}

impl Sampler {
    /// A sampler over `examples` of placements with `object_counts[p]` objects.
    pub fn new(examples: &[Example], object_counts: &[usize]) -> Sampler {
        let mut of_placement = vec![Vec::new(); object_counts.len()];
        for (i, e) in examples.iter().enumerate() {
            of_placement[e.placement].push(i);
        }
        let mut by_count: Vec<(usize, Vec<usize>)> = Vec::new();
        for (p, &k) in object_counts.iter().enumerate() {
            if of_placement[p].is_empty() {
                continue;
            }
            match by_count.iter_mut().find(|(c, _)| *c == k) {
                Some((_, v)) => v.push(p),
                None => by_count.push((k, vec![p])),
            }
        }
        by_count.sort_by_key(|(k, _)| *k);
        let weights = by_count
            .iter()
            .map(|(_, ps)| ps.iter().map(|&p| of_placement[p].len() as f64).sum())
            .collect();
        Sampler {
            by_count,
            of_placement,
            weights,
        }
    }

    /// Whether there is nothing to draw.
    pub fn is_empty(&self) -> bool {
        self.by_count.is_empty()
    }

    /// One batch.
    pub fn draw(
        &self,
        rng: &mut Rng,
        placements: usize,
        per: usize,
        steps: usize,
        values: usize,
    ) -> BatchPick {
        let total: f64 = self.weights.iter().sum();
        let mut u = rng.uniform() * total;
        let mut group = self.by_count.len() - 1;
        for (i, w) in self.weights.iter().enumerate() {
            if u < *w {
                group = i;
                break;
            }
            u -= w;
        }
        let ps = &self.by_count[group].1;
        let mut pick = BatchPick {
            placements: Vec::with_capacity(placements),
            examples: Vec::with_capacity(placements * per),
            t: Vec::with_capacity(placements * per),
            noise: Vec::with_capacity(placements * per * values),
        };
        for _ in 0..placements {
            let p = ps[rng.below(ps.len() as u64) as usize];
            pick.placements.push(p);
            let ex = &self.of_placement[p];
            for _ in 0..per {
                pick.examples.push(ex[rng.below(ex.len() as u64) as usize]);
                pick.t.push(rng.below(steps as u64) as usize);
            }
        }
        for _ in 0..placements * per * values {
            pick.noise.push(rng.normal() as f32);
        }
        pick
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shaping_inverts_and_quiets_only_the_directions_the_data_does_not_use() {
        // Values that vary along (1, 1, 0) (variance 3) and a little along (1, -1, 0)
        // (variance 0.03), never along z.
        let mut rng = Rng::new(7);
        let examples: Vec<Example> = (0..4000)
            .map(|i| {
                let (a, b) = (rng.normal() * 1.5f64.sqrt(), rng.normal() * 0.015f64.sqrt());
                Example {
                    grasp_id: i,
                    placement: 0,
                    x0: vec![(a + b) as f32, (a - b) as f32, 0.0],
                }
            })
            .collect();
        let s = Shaping::fit(&examples, 3, 1e-4).expect("a shaping");
        let n = Normalisation {
            shaping: Some(s),
            ..Normalisation::keypoints(&[0.0; 3], &[1.0; 3])
        };
        let u = [0.3f32, -0.7, 0.2];
        let back = n.colour(&n.whiten(&u));
        assert!(
            u.iter().zip(&back).all(|(a, b)| (a - b).abs() < 1e-4),
            "{back:?}"
        );
        // Unit noise in the diffusion's coordinates, seen in the values: unchanged along the
        // direction of more than average variance (mean 1.01), scaled by
        // sqrt(variance / mean) along the small one and by sqrt(floor) along z.
        let along = |d: [f32; 3]| {
            let c = n.colour(&d);
            let len = d.iter().map(|v| v * v).sum::<f32>().sqrt();
            c.iter().map(|v| v * v).sum::<f32>().sqrt() / len
        };
        let mean = (3.0 + 0.03) / 3.0;
        assert!(
            (along([1.0, 1.0, 0.0]) - 1.0).abs() < 0.03,
            "{}",
            along([1.0, 1.0, 0.0])
        );
        let small = (0.03f32 / mean).sqrt();
        assert!((along([1.0, -1.0, 0.0]) - small).abs() < 0.02 * small / 0.1);
        assert!((along([0.0, 0.0, 1.0]) - 0.01).abs() < 1e-4);
        // No examples, no shaping.
        assert!(Shaping::fit(&[], 3, 1e-4).is_none());
    }

    #[test]
    fn normalisation_round_trips_and_keeps_geometry() {
        let mean = [0.0f32, 0.0, 0.1, 0.02, 0.0, 0.12];
        let std = [0.01f32, 0.02, 0.01, 0.01, 0.02, 0.01];
        let n = Normalisation::keypoints(&mean, &std);
        assert_eq!(n.tokens(), 2);
        let v = [0.005f32, -0.01, 0.11, 0.03, 0.01, 0.1];
        let x = n.encode(&v);
        let back = n.decode(&x);
        for i in 0..6 {
            assert!((back[i] - v[i]).abs() < 1e-6);
        }
        // The hand frame of a keypoint equals the point map of its position.
        let f = n.hand_frame(&x);
        let p = n.point([v[3], v[4], v[5]]);
        for a in 0..3 {
            assert!((f[3 + a] - p[a]).abs() < 1e-5);
        }
    }

    #[test]
    fn batches_hold_one_object_count() {
        let ex: Vec<Example> = (0..12)
            .map(|i| Example {
                grasp_id: i,
                placement: (i % 4) as usize,
                x0: vec![0.0; 3],
            })
            .collect();
        let s = Sampler::new(&ex, &[1, 2, 1, 2]);
        let mut rng = Rng::new(3);
        for _ in 0..20 {
            let b = s.draw(&mut rng, 2, 3, 100, 3);
            let k: Vec<usize> = b.placements.iter().map(|p| [1, 2, 1, 2][*p]).collect();
            assert!(k.iter().all(|c| *c == k[0]));
            for (j, e) in b.examples.iter().enumerate() {
                assert_eq!(ex[*e].placement, b.placements[j / 3]);
            }
            assert_eq!(b.noise.len(), 18);
        }
    }
}

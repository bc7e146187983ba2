//! The denoising network (the paper's Sec. II-B after SceneDiffuser), in burn on the `flex`
//! CPU backend.
//!
//! Shapes (`P` placements of `K` objects each, `G` grasps per placement, `B = P * G`, `N`
//! hand tokens, `d` model width, `C1`/`N1` and `C2`/`N2` the two set-abstraction levels):
//!
//! - object encoder: per object, level 1 runs a shared MLP `3 -> h -> h` over the `N1`
//!   neighbours of each of `C1` centres (relative positions) and max-pools: `[P*K*C1, h]`;
//!   level 2 gathers `N2` level-1 features per each of `C2` centres, appends their relative
//!   positions, runs `h+3 -> d -> d` and max-pools: `[P*K*C2, d]`; plus a linear map of the
//!   centre's position and, with `object_embedding`, the object-instance embedding. The
//!   tokens of a placement's objects are concatenated: `[P, K*C2, d]`.
//! - hand tokens: per token its three noisy values and their Cartesian frame (`6 -> d`), a
//!   learned token embedding and the timestep embedding: `[B, N, d]`.
//! - `L` blocks, each (pre-norm, residual) self-attention over the hand tokens,
//!   cross-attention (hand tokens query their placement's object tokens; the `G` grasps of
//!   a placement are folded into the query axis, so object keys and values are computed
//!   once per placement) and a ReLU MLP `d -> 2d -> d`.
//! - output: layer norm and `d -> 3` per token, the predicted noise `[B, N, 3]`.

use burn::module::{Module, ModuleMapper, Param};
use burn::nn::{Embedding, EmbeddingConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::module::attention;
use burn::tensor::{Device, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use super::data::GroupingMetres;
use crate::math::Rng;

/// The network's sizes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct NetConfig {
    /// Model width d.
    pub width: usize,
    /// Transformer blocks L.
    pub layers: usize,
    /// Attention heads (dividing `width`).
    pub heads: usize,
    /// Width of the level-1 point features.
    pub point_width: usize,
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
    /// Add the learned object-instance embedding to the object tokens (Table IIa).
    pub object_embedding: bool,
}

impl Default for NetConfig {
    fn default() -> Self {
        let g = GroupingMetres::default();
        NetConfig {
            width: 96,
            layers: 3,
            heads: 4,
            point_width: 64,
            c1: g.c1,
            n1: g.n1,
            r1_m: g.r1_m,
            c2: g.c2,
            n2: g.n2,
            r2_m: g.r2_m,
            object_embedding: true,
        }
    }
}

impl NetConfig {
    /// The set-abstraction grouping.
    pub fn grouping(&self) -> GroupingMetres {
        GroupingMetres {
            c1: self.c1,
            n1: self.n1,
            r1_m: self.r1_m,
            c2: self.c2,
            n2: self.n2,
            r2_m: self.r2_m,
        }
    }
}

/// Objects per placement at most (instance embeddings).
const MAX_INSTANCES: usize = 5;

/// A two-layer ReLU MLP (ReLU after both layers, as PointNet's shared MLPs).
#[derive(Module, Debug)]
pub struct PointMlp {
    a: Linear,
    b: Linear,
}

impl PointMlp {
    fn new(d_in: usize, d_hidden: usize, d_out: usize, device: &Device) -> PointMlp {
        PointMlp {
            a: LinearConfig::new(d_in, d_hidden).init(device),
            b: LinearConfig::new(d_hidden, d_out).init(device),
        }
    }

    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        relu(self.b.forward(relu(self.a.forward(x))))
    }
}

/// Multi-head attention with separate query and key/value inputs (fused kernel, no
/// dropout).
#[derive(Module, Debug)]
pub struct Attention {
    query: Linear,
    key: Linear,
    value: Linear,
    output: Linear,
    heads: usize,
}

impl Attention {
    fn new(d: usize, heads: usize, device: &Device) -> Attention {
        Attention {
            query: LinearConfig::new(d, d).init(device),
            key: LinearConfig::new(d, d).init(device),
            value: LinearConfig::new(d, d).init(device),
            output: LinearConfig::new(d, d).init(device),
            heads,
        }
    }

    /// `q`: `[b, lq, d]`, `kv`: `[b, lk, d]` -> `[b, lq, d]`.
    fn forward(&self, q: Tensor<3>, kv: Tensor<3>) -> Tensor<3> {
        let [b, lq, d] = q.dims();
        let [_, lk, _] = kv.dims();
        let h = self.heads;
        let split = |x: Tensor<3>, l: usize| x.reshape([b, l, h, d / h]).swap_dims(1, 2);
        let qh = split(rows(&self.query, q), lq);
        let kh = split(rows(&self.key, kv.clone()), lk);
        let vh = split(rows(&self.value, kv), lk);
        let ctx = attention(qh, kh, vh, None, None, Default::default());
        rows(&self.output, ctx.swap_dims(1, 2).reshape([b, lq, d]))
    }
}

/// One denoiser block.
#[derive(Module, Debug)]
pub struct Block {
    norm_self: LayerNorm,
    self_attn: Attention,
    norm_cross: LayerNorm,
    cross_attn: Attention,
    norm_mlp: LayerNorm,
    mlp_a: Linear,
    mlp_b: Linear,
}

impl Block {
    fn new(d: usize, heads: usize, device: &Device) -> Block {
        Block {
            norm_self: LayerNormConfig::new(d).init(device),
            self_attn: Attention::new(d, heads, device),
            norm_cross: LayerNormConfig::new(d).init(device),
            cross_attn: Attention::new(d, heads, device),
            norm_mlp: LayerNormConfig::new(d).init(device),
            mlp_a: LinearConfig::new(d, 2 * d).init(device),
            mlp_b: LinearConfig::new(2 * d, d).init(device),
        }
    }

    /// `h`: `[P*G, N, d]`, `objects`: `[P, M, d]`.
    fn forward(&self, h: Tensor<3>, objects: Tensor<3>) -> Tensor<3> {
        let [b, n, d] = h.dims();
        let [p, _, _] = objects.dims();
        let x = self.norm_self.forward(h.clone());
        let h = h + self.self_attn.forward(x.clone(), x);
        let x = self
            .norm_cross
            .forward(h.clone())
            .reshape([p, (b / p) * n, d]);
        let h = h + self.cross_attn.forward(x, objects).reshape([b, n, d]);
        let x = self.norm_mlp.forward(h.clone());
        h + rows(&self.mlp_b, relu(rows(&self.mlp_a, x)))
    }
}

/// The object tokens' inputs for `P` placements of `K` objects (see the module docs).
#[derive(Debug, Clone)]
pub struct ObjectInputs {
    /// Placements.
    pub placements: usize,
    /// Objects per placement.
    pub objects: usize,
    /// `[P*K*C1*N1, 3]`.
    pub rel1: Tensor<2>,
    /// `[P*K*C2*N2]`, rows of the level-1 features.
    pub idx2: Tensor<1, Int>,
    /// `[P*K*C2*N2, 3]`.
    pub rel2: Tensor<2>,
    /// `[P*K*C2, 3]`.
    pub centres2: Tensor<2>,
    /// `[P*K, 1]` instance index per object.
    pub instance: Tensor<2, Int>,
}

/// The denoiser: object encoder, hand-token transformer, noise head.
#[derive(Module, Debug)]
pub struct Denoiser {
    level1: PointMlp,
    level2: PointMlp,
    centre: Linear,
    instance: Option<Embedding>,
    hand_in: Linear,
    token: Embedding,
    time_a: Linear,
    time_b: Linear,
    blocks: Vec<Block>,
    norm_out: LayerNorm,
    head: Linear,
    tokens: usize,
    width: usize,
    c1: usize,
    n1: usize,
    c2: usize,
    n2: usize,
}

impl Denoiser {
    /// A network for `tokens` hand tokens, its parameters drawn from `seed` (uniform
    /// +-1/sqrt(fan-in) for weights, zero biases, unit norms, N(0, 0.02) embeddings) so that
    /// initialisation does not depend on the backend's random state.
    pub fn new(cfg: &NetConfig, tokens: usize, seed: u64, device: &Device) -> Denoiser {
        let d = cfg.width;
        let g = &cfg.grouping();
        let net = Denoiser {
            level1: PointMlp::new(3, cfg.point_width, cfg.point_width, device),
            level2: PointMlp::new(cfg.point_width + 3, d, d, device),
            centre: LinearConfig::new(3, d).init(device),
            instance: cfg
                .object_embedding
                .then(|| EmbeddingConfig::new(MAX_INSTANCES, d).init(device)),
            hand_in: LinearConfig::new(6, d).init(device),
            token: EmbeddingConfig::new(tokens.max(1), d).init(device),
            time_a: LinearConfig::new(d, d).init(device),
            time_b: LinearConfig::new(d, d).init(device),
            blocks: (0..cfg.layers)
                .map(|_| Block::new(d, cfg.heads, device))
                .collect(),
            norm_out: LayerNormConfig::new(d).init(device),
            head: LinearConfig::new(d, 3).init(device),
            tokens,
            width: d,
            c1: g.c1,
            n1: g.n1,
            c2: g.c2,
            n2: g.n2,
        };
        net.map(&mut SeededInit {
            rng: Rng::new(seed),
            path: Vec::new(),
        })
    }

    /// Hand tokens.
    pub fn tokens(&self) -> usize {
        self.tokens
    }

    /// The object tokens `[P, K*C2, d]`.
    pub fn encode(&self, o: &ObjectInputs) -> Tensor<3> {
        let (p, k, d) = (o.placements, o.objects, self.width);
        let h = self.level1.forward(o.rel1.clone());
        let pw = h.dims()[1];
        let f1 = h
            .reshape([p * k * self.c1, self.n1, pw])
            .max_dim(1)
            .reshape([p * k * self.c1, pw]);
        let g = Tensor::cat(vec![f1.select(0, o.idx2.clone()), o.rel2.clone()], 1);
        let f2 = self
            .level2
            .forward(g)
            .reshape([p * k * self.c2, self.n2, d])
            .max_dim(1)
            .reshape([p * k * self.c2, d]);
        let tok = (f2 + self.centre.forward(o.centres2.clone())).reshape([p * k, self.c2, d]);
        let tok = match &self.instance {
            Some(e) => tok + e.forward(o.instance.clone()),
            None => tok,
        };
        tok.reshape([p, k * self.c2, d])
    }

    /// The predicted noise `[B, N, 3]` for noisy values `x` and their Cartesian frame
    /// (`[B, N, 3]` each), timesteps `t` (one per grasp) and the object tokens of `P`
    /// placements (`B / P` grasps each, placement-major).
    pub fn forward(
        &self,
        x: Tensor<3>,
        frame: Tensor<3>,
        t: &[usize],
        objects: Tensor<3>,
    ) -> Tensor<3> {
        let [b, n, _] = x.dims();
        let device = x.device();
        let d = self.width;
        let ids = Tensor::<1, Int>::arange(0..n as i64, &device).reshape([1, n]);
        let temb =
            Tensor::<2>::from_data(TensorData::new(timestep_features(t, d), [b, d]), &device);
        let temb = self.time_b.forward(relu(self.time_a.forward(temb)));
        let mut h = rows(&self.hand_in, Tensor::cat(vec![x, frame], 2))
            + self.token.forward(ids)
            + temb.reshape([b, 1, d]);
        for block in &self.blocks {
            h = block.forward(h, objects.clone());
        }
        rows(&self.head, self.norm_out.forward(h))
    }
}

/// `linear` applied to every row of `x` (`[b, n, d_in]` -> `[b, n, d_out]`) as one
/// `[b*n, d_in] x [d_in, d_out]` product. burn keeps a 3-d input batched (`b` products of
/// `n` rows each, and so its gradient) when `n` rows look square enough, which for a few
/// dozen tokens is several times slower on the CPU than the one product.
fn rows(linear: &Linear, x: Tensor<3>) -> Tensor<3> {
    let [b, n, d] = x.dims();
    let y = linear.forward(x.reshape([b * n, d]));
    let out = y.dims()[1];
    y.reshape([b, n, out])
}

/// Sinusoidal timestep features `[len(t) * d]` (half sines, half cosines, geometric
/// frequencies from 1 to 1/10,000).
pub fn timestep_features(t: &[usize], d: usize) -> Vec<f32> {
    let half = d / 2;
    let mut out = vec![0f32; t.len() * d];
    for (i, &ti) in t.iter().enumerate() {
        for j in 0..half {
            let f = (-(10_000f64.ln()) * j as f64 / half.max(1) as f64).exp();
            let a = ti as f64 * f;
            out[i * d + j] = a.sin() as f32;
            out[i * d + half + j] = a.cos() as f32;
        }
    }
    out
}

/// Draws every float parameter from a seeded stream by its path: `*.weight` of linears
/// uniform +-1/sqrt(fan-in), `*.bias` and norm betas zero, norm gammas one, embeddings
/// N(0, 0.02).
struct SeededInit {
    rng: Rng,
    path: Vec<String>,
}

impl ModuleMapper for SeededInit {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let last = self.path.last().map(String::as_str).unwrap_or("");
        let parent = self
            .path
            .iter()
            .rev()
            .nth(1)
            .map(String::as_str)
            .unwrap_or("");
        let is_norm = parent.starts_with("norm");
        let is_embedding = matches!(parent, "token" | "instance");
        let rng = &mut self.rng;
        param.map(|t| {
            let shape = t.shape();
            let dims: Vec<usize> = shape.iter().copied().collect();
            let n: usize = dims.iter().product();
            let values: Vec<f32> = if is_embedding {
                (0..n).map(|_| (rng.normal() * 0.02) as f32).collect()
            } else if is_norm {
                vec![if last == "gamma" { 1.0 } else { 0.0 }; n]
            } else if last == "weight" && D == 2 {
                let bound = 1.0 / (dims[0] as f64).sqrt();
                (0..n).map(|_| rng.range(-bound, bound) as f32).collect()
            } else {
                vec![0.0; n]
            };
            let device = t.device();
            let grad = t.is_require_grad();
            Tensor::<D>::from_data(TensorData::new(values, dims.clone()), &device)
                .set_require_grad(grad)
        })
    }
}

pub use crate::nn::{
    LoadError, Tensors, load_parameters, load_parameters_with_ids, parameter_ids, parameters,
};

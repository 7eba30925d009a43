//! The critic ensemble: E MLPs (2x256 with LayerNorm) evaluated as one
//! batched matrix product per layer (stacked weights, `baddbmm`), not a loop
//! of E modules.

use tch::{Tensor, nn};

use super::Precision;
use crate::fused;

/// E dense layers at once: weights `[E, in, out]`, biases `[E, 1, out]`.
#[derive(Debug)]
pub struct EnsembleDense {
    /// `[E, in, out]`.
    pub weight: Tensor,
    /// `[E, 1, out]`.
    pub bias: Tensor,
}

impl EnsembleDense {
    /// `members` layers of `inputs` -> `outputs`, each initialised like
    /// PyTorch's `nn.Linear`.
    pub fn new(path: &nn::Path, members: i64, inputs: i64, outputs: i64) -> Self {
        let bound = 1.0 / (inputs as f64).sqrt();
        Self {
            weight: path.uniform("weight", &[members, inputs, outputs], -bound, bound),
            bias: path.uniform("bias", &[members, 1, outputs], -bound, bound),
        }
    }

    /// `x: [E', B, in]` -> `[E', B, out]`, for the members `index` (all when None).
    pub fn forward(&self, x: &Tensor, index: Option<&Tensor>, precision: Precision) -> Tensor {
        match index {
            None => precision.baddbmm(&self.bias, x, &self.weight),
            Some(i) => precision.baddbmm(
                &self.bias.index_select(0, i),
                x,
                &self.weight.index_select(0, i),
            ),
        }
    }
}

/// Per-member layer norm: normalisation over features, then a per-member
/// affine `[E, 1, features]`.
#[derive(Debug)]
pub struct EnsembleLayerNorm {
    /// `[E, 1, features]`.
    pub gamma: Tensor,
    /// `[E, 1, features]`.
    pub beta: Tensor,
}

impl EnsembleLayerNorm {
    /// Per-member layer norms of `features`.
    pub fn new(path: &nn::Path, members: i64, features: i64) -> Self {
        Self {
            gamma: path.ones("gamma", &[members, 1, features]),
            beta: path.zeros("beta", &[members, 1, features]),
        }
    }

    /// `relu(norm(x) * gamma + beta)` for `x: [E', B, features]`, in one
    /// fused pass forward and one backward ([`crate::fused`]).
    pub fn forward_relu(&self, x: &Tensor, index: Option<&Tensor>) -> Tensor {
        let fused = match index {
            None => fused::layer_norm_affine_relu(x, &self.gamma, &self.beta, 1e-5),
            Some(i) => fused::layer_norm_affine_relu(
                x,
                &self.gamma.index_select(0, i),
                &self.beta.index_select(0, i),
                1e-5,
            ),
        };
        // Invariant: x is this member's dense output [E', B, features]; panic as tch's ops do.
        fused.unwrap_or_else(|e| panic!("critic layer norm of {:?}: {e}", x.size()))
    }
}

/// E critics `Q_i(z, a)`: Dense -> LayerNorm -> ReLU, twice, then Dense to 1.
#[derive(Debug)]
pub struct CriticEnsemble {
    layers: Vec<(EnsembleDense, EnsembleLayerNorm)>,
    head: EnsembleDense,
    members: i64,
}

impl CriticEnsemble {
    /// `members` critics over `inputs` features (latent + action) with the
    /// given hidden widths.
    pub fn new(path: &nn::Path, members: i64, inputs: i64, hidden: &[i64]) -> Self {
        let mut layers = Vec::with_capacity(hidden.len());
        let mut width = inputs;
        for (i, &h) in hidden.iter().enumerate() {
            let p = path.sub(format!("layer{i}"));
            layers.push((
                EnsembleDense::new(&(&p / "dense"), members, width, h),
                EnsembleLayerNorm::new(&(&p / "norm"), members, h),
            ));
            width = h;
        }
        Self {
            layers,
            head: EnsembleDense::new(&(path / "head"), members, width, 1),
            members,
        }
    }

    /// Number of critics.
    pub fn members(&self) -> i64 {
        self.members
    }

    /// `Q` of every member (or of the members `index`): `x: [B, in]` -> `[E', B]`.
    pub fn forward(&self, x: &Tensor, index: Option<&Tensor>, precision: Precision) -> Tensor {
        let e = index.map_or(self.members, |i| i.size()[0]);
        let size = x.size();
        let mut h = x.unsqueeze(0).expand([e, size[0], size[1]], false);
        for (dense, norm) in &self.layers {
            h = norm.forward_relu(&dense.forward(&h, index, precision), index);
        }
        self.head.forward(&h, index, precision).squeeze_dim(-1)
    }
}

/// The naive baseline: E separate MLP modules evaluated one after another
/// and stacked. Same maths as [`CriticEnsemble`]; used by the benchmark.
#[derive(Debug)]
pub struct LoopedCritics {
    members: Vec<(Vec<(super::Dense, super::LayerNorm)>, super::Dense)>,
}

impl LoopedCritics {
    /// `members` separate critics.
    pub fn new(path: &nn::Path, members: i64, inputs: i64, hidden: &[i64]) -> Self {
        let members = (0..members)
            .map(|m| {
                let p = path.sub(format!("member{m}"));
                let mut width = inputs;
                let layers = hidden
                    .iter()
                    .enumerate()
                    .map(|(i, &h)| {
                        let l = (
                            super::Dense::new(&(&p / format!("dense{i}")), width, h),
                            super::LayerNorm::new(&(&p / format!("norm{i}")), h),
                        );
                        width = h;
                        l
                    })
                    .collect();
                (layers, super::Dense::new(&(&p / "head"), width, 1))
            })
            .collect();
        Self { members }
    }

    /// Same contract as [`CriticEnsemble::forward`].
    pub fn forward(&self, x: &Tensor, index: Option<&Tensor>, precision: Precision) -> Tensor {
        let chosen: Vec<usize> = match index {
            None => (0..self.members.len()).collect(),
            Some(i) => Vec::<i64>::try_from(i)
                .unwrap_or_default()
                .into_iter()
                .map(|m| m as usize)
                .collect(),
        };
        let outputs: Vec<Tensor> = chosen
            .into_iter()
            .map(|m| {
                let (layers, head) = &self.members[m];
                let mut h = x.shallow_clone();
                for (dense, norm) in layers {
                    h = norm.forward_relu(&dense.forward(&h, precision));
                }
                head.forward(&h, precision).squeeze_dim(-1)
            })
            .collect();
        Tensor::stack(&outputs, 0)
    }
}

/// A critic ensemble, batched (the learner's) or looped (the baseline).
#[derive(Debug)]
pub enum Critics {
    /// One batched computation per layer.
    Batched(CriticEnsemble),
    /// A loop of separate modules.
    Looped(LoopedCritics),
}

impl Critics {
    /// `Q` of every member or of `index`: `[E', B]`.
    pub fn forward(&self, x: &Tensor, index: Option<&Tensor>, precision: Precision) -> Tensor {
        match self {
            Self::Batched(c) => c.forward(x, index, precision),
            Self::Looped(c) => c.forward(x, index, precision),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// One member as a plain MLP, built from the ensemble's weights.
    fn member_forward(c: &CriticEnsemble, m: i64, x: &Tensor) -> Tensor {
        let mut h = x.shallow_clone();
        for (dense, norm) in &c.layers {
            let w = dense.weight.get(m);
            let b = dense.bias.get(m).squeeze_dim(0);
            h = h.matmul(&w) + b;
            let width = h.size()[1];
            h = h.layer_norm(
                [width],
                Some(&norm.gamma.get(m).squeeze_dim(0)),
                Some(&norm.beta.get(m).squeeze_dim(0)),
                1e-5,
                false,
            );
            h = h.relu();
        }
        (h.matmul(&c.head.weight.get(m)) + c.head.bias.get(m).squeeze_dim(0)).squeeze_dim(-1)
    }

    #[test]
    fn the_batched_ensemble_equals_ten_separate_mlps() {
        tch::manual_seed(3);
        let vs = nn::VarStore::new(Device::Cpu);
        let critic = CriticEnsemble::new(&vs.root(), 10, 35, &[256, 256]);
        // Make the affine parameters non-trivial so they are checked too.
        tch::no_grad(|| {
            for (_, norm) in &critic.layers {
                let _ = norm.gamma.shallow_clone().uniform_(0.5, 1.5);
                let _ = norm.beta.shallow_clone().uniform_(-0.5, 0.5);
            }
        });
        let x = Tensor::randn([64, 35], (Kind::Float, Device::Cpu));
        let all = critic.forward(&x, None, Precision::Fp32);
        assert_eq!(all.size(), vec![10, 64]);
        for m in 0..10 {
            let single = member_forward(&critic, m, &x);
            let diff = (all.get(m) - single).abs().max().double_value(&[]);
            assert!(diff < 1e-5, "member {m} differs by {diff}");
        }
        // A subset computes exactly those members.
        let index = Tensor::from_slice(&[7i64, 2]);
        let some = critic.forward(&x, Some(&index), Precision::Fp32);
        assert_eq!(some.size(), vec![2, 64]);
        let diff = (some.get(0) - all.get(7)).abs().max().double_value(&[]);
        assert!(diff < 1e-6);
        let diff = (some.get(1) - all.get(2)).abs().max().double_value(&[]);
        assert!(diff < 1e-6);
    }

    #[test]
    fn bf16_products_stay_close_to_fp32() {
        tch::manual_seed(4);
        let vs = nn::VarStore::new(Device::Cpu);
        let critic = CriticEnsemble::new(&vs.root(), 4, 35, &[256, 256]);
        let x = Tensor::randn([32, 35], (Kind::Float, Device::Cpu));
        let a = critic.forward(&x, None, Precision::Fp32);
        let b = critic.forward(&x, None, Precision::Bf16);
        assert_eq!(b.kind(), Kind::Float);
        let diff = (a - b).abs().max().double_value(&[]);
        assert!(diff < 0.05, "bf16 drifted by {diff}");
    }
}

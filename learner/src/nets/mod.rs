//! The networks of RLPD: a critic ensemble computed as one batched
//! computation, a tanh-Gaussian actor, and observation encoders.

pub mod actor;
pub mod encoder;
pub mod ensemble;

use tch::{Kind, Tensor};

/// Matrix products in bf16 (weights, optimizer state and losses stay fp32),
/// or all fp32.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// Everything in fp32.
    #[default]
    Fp32,
    /// Matrix products and convolutions in bf16, accumulating into fp32 outputs.
    Bf16,
}

/// Whether this machine's CPU multiplies bf16 in hardware (`amx_bf16` or
/// `avx512_bf16` in `/proc/cpuinfo`; no where it cannot be read). Without,
/// libtorch converts every bf16 product: on the 2-core AMD EPYC (AVX2)
/// development VM the state learner ran 0.5 updates/s in bf16 against
/// 13.3 in fp32 (`BENCHMARKS.md`).
pub fn cpu_multiplies_bf16() -> bool {
    runfiles::manifest::cpu_flags()
        .iter()
        .any(|f| f == "amx_bf16" || f == "avx512_bf16")
}

impl Precision {
    /// `x @ w` in this precision; the result is fp32.
    pub fn matmul(self, x: &Tensor, w: &Tensor) -> Tensor {
        match self {
            Self::Fp32 => x.matmul(w),
            Self::Bf16 => x
                .to_kind(Kind::BFloat16)
                .matmul(&w.to_kind(Kind::BFloat16))
                .to_kind(Kind::Float),
        }
    }

    /// `b + x @ w` over a leading ensemble dimension, in this precision.
    pub fn baddbmm(self, b: &Tensor, x: &Tensor, w: &Tensor) -> Tensor {
        match self {
            Self::Fp32 => b.baddbmm(x, w, 1.0, 1.0),
            Self::Bf16 => {
                x.to_kind(Kind::BFloat16)
                    .bmm(&w.to_kind(Kind::BFloat16))
                    .to_kind(Kind::Float)
                    + b
            }
        }
    }
}

/// A dense layer whose weights are stored `[in, out]` so `x @ w` needs no
/// transpose; initialised like PyTorch's `nn.Linear`.
#[derive(Debug)]
pub struct Dense {
    /// `[in, out]`.
    pub weight: Tensor,
    /// `[out]`.
    pub bias: Tensor,
}

impl Dense {
    /// A layer under `path` mapping `inputs` to `outputs` features.
    pub fn new(path: &tch::nn::Path, inputs: i64, outputs: i64) -> Self {
        let bound = 1.0 / (inputs as f64).sqrt();
        Self {
            weight: path.uniform("weight", &[inputs, outputs], -bound, bound),
            bias: path.uniform("bias", &[outputs], -bound, bound),
        }
    }

    /// `x @ w + b` (one fused `addmm` for a matrix in fp32).
    pub fn forward(&self, x: &Tensor, precision: Precision) -> Tensor {
        if precision == Precision::Fp32 && x.dim() == 2 {
            return self.bias.addmm(x, &self.weight);
        }
        precision.matmul(x, &self.weight) + &self.bias
    }
}

/// Layer normalisation over the last dimension with a learned affine.
#[derive(Debug)]
pub struct LayerNorm {
    /// Scale, `[features]`.
    pub gamma: Tensor,
    /// Shift, `[features]`.
    pub beta: Tensor,
    features: i64,
}

impl LayerNorm {
    /// A layer norm of `features` under `path`.
    pub fn new(path: &tch::nn::Path, features: i64) -> Self {
        Self {
            gamma: path.ones("gamma", &[features]),
            beta: path.zeros("beta", &[features]),
            features,
        }
    }

    /// Normalises the last dimension of `x`.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        x.layer_norm(
            [self.features],
            Some(&self.gamma),
            Some(&self.beta),
            1e-5,
            false,
        )
    }

    /// `relu(forward(x))` in one fused pass ([`crate::fused`]).
    pub fn forward_relu(&self, x: &Tensor) -> Tensor {
        crate::fused::layer_norm_affine_relu(x, &self.gamma, &self.beta, 1e-5)
            // Invariant: x is the dense layer's output [.., features]; panic as tch's ops do.
            .unwrap_or_else(|e| panic!("layer norm of {:?}: {e}", x.size()))
    }
}

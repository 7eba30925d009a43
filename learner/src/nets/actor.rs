//! The tanh-Gaussian actor: an MLP from the latent to the mean and log
//! standard deviation of a Gaussian, squashed by tanh into [-1, 1].

use tch::{Tensor, nn};

use super::{Dense, Precision};

const LOG_STD_MIN: f64 = -20.0;
const LOG_STD_MAX: f64 = 2.0;
const HALF_LOG_TWO_PI: f64 = 0.918_938_533_204_672_8;

/// The policy head.
#[derive(Debug)]
pub struct TanhGaussianActor {
    trunk: Vec<Dense>,
    head: Dense,
    action_dim: i64,
}

impl TanhGaussianActor {
    /// An actor over `inputs` latent features.
    pub fn new(path: &nn::Path, inputs: i64, hidden: &[i64], action_dim: i64) -> Self {
        let mut trunk = Vec::with_capacity(hidden.len());
        let mut width = inputs;
        for (i, &h) in hidden.iter().enumerate() {
            trunk.push(Dense::new(&(path / format!("layer{i}")), width, h));
            width = h;
        }
        Self {
            trunk,
            head: Dense::new(&(path / "head"), width, 2 * action_dim),
            action_dim,
        }
    }

    /// Action dimension.
    pub fn action_dim(&self) -> i64 {
        self.action_dim
    }

    /// Mean and clamped log standard deviation of the pre-tanh Gaussian.
    pub fn distribution(&self, latent: &Tensor, precision: Precision) -> (Tensor, Tensor) {
        let mut h = latent.shallow_clone();
        for layer in &self.trunk {
            h = layer.forward(&h, precision).relu();
        }
        let out = self.head.forward(&h, precision);
        let parts = out.chunk(2, -1);
        (
            parts[0].shallow_clone(),
            parts[1].clamp(LOG_STD_MIN, LOG_STD_MAX),
        )
    }

    /// A reparameterised sample and its log-probability (summed over
    /// action dimensions), `[B, A]` and `[B]`.
    pub fn sample(&self, latent: &Tensor, precision: Precision) -> (Tensor, Tensor) {
        let (mean, log_std) = self.distribution(latent, precision);
        let noise = mean.randn_like();
        let pre_tanh = &mean + log_std.exp() * &noise;
        let action = pre_tanh.tanh();
        (action, tanh_gaussian_log_prob(&noise, &log_std, &pre_tanh))
    }

    /// The deterministic action tanh(mean), for evaluation.
    pub fn mode(&self, latent: &Tensor, precision: Precision) -> Tensor {
        self.distribution(latent, precision).0.tanh()
    }
}

/// log pi(a) of a = tanh(u), u = mean + std * noise, summed over the last
/// dimension. Uses log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)).
pub fn tanh_gaussian_log_prob(noise: &Tensor, log_std: &Tensor, pre_tanh: &Tensor) -> Tensor {
    let gaussian = noise.pow_tensor_scalar(2) * -0.5 - log_std - HALF_LOG_TWO_PI;
    let squash = (-pre_tanh - (pre_tanh * -2.0).softplus() + std::f64::consts::LN_2) * 2.0;
    (gaussian - squash).sum_dim_intlist(-1, false, tch::Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn log_prob_matches_the_change_of_variables_formula() {
        let noise = Tensor::from_slice(&[0.3f32, -1.2]).reshape([1, 2]);
        let log_std = Tensor::from_slice(&[-0.5f32, 0.2]).reshape([1, 2]);
        let mean = Tensor::from_slice(&[0.1f32, 0.4]).reshape([1, 2]);
        let u = &mean + log_std.exp() * &noise;
        let got = tanh_gaussian_log_prob(&noise, &log_std, &u).double_value(&[0]);
        // By hand: sum_i [N(u_i; m_i, s_i) log-density - log(1 - tanh(u_i)^2)].
        let mut expected = 0.0;
        for i in 0..2 {
            let (n, ls, ui) = (
                noise.double_value(&[0, i]),
                log_std.double_value(&[0, i]),
                u.double_value(&[0, i]),
            );
            let density = -0.5 * n * n - ls - 0.5 * (2.0 * std::f64::consts::PI).ln();
            expected += density - (1.0 - ui.tanh().powi(2)).ln();
        }
        assert!((got - expected).abs() < 1e-5, "{got} vs {expected}");
    }

    #[test]
    fn samples_lie_in_the_unit_box() {
        tch::manual_seed(1);
        let vs = nn::VarStore::new(Device::Cpu);
        let actor = TanhGaussianActor::new(&vs.root(), 12, &[64, 64], 5);
        let z = Tensor::randn([128, 12], (Kind::Float, Device::Cpu)) * 10.0;
        let (a, logp) = actor.sample(&z, Precision::Fp32);
        assert_eq!(a.size(), vec![128, 5]);
        assert_eq!(logp.size(), vec![128]);
        assert!(a.abs().max().double_value(&[]) <= 1.0);
        assert!(bool::try_from(logp.isfinite().all()).unwrap_or(false));
        let m = actor.mode(&z, Precision::Fp32);
        assert!(m.abs().max().double_value(&[]) <= 1.0);
    }
}
